"""`zenav export`: a checkpoint's greedy actor as ONNX and TorchScript, with `policy.json`.

The ONNX graph is written directly from the actor's layers with the `onnx` package (no tracing):
Gemm + Relu for each hidden layer, Gemm for the output head (SAC's mean head; TD3/DDPG's
action head), then Tanh: exactly `network.greedy(obs)` (networks.py: SAC acts greedily with
tanh(mean)). Input `obs` (batch, 25) float32, output `action` (batch, 2) float32 in [-1, 1].
TorchScript (`torch.jit.trace` of the same greedy function) is written beside it for torch users,
and `policy.pt`, the checkpoint's actor alone (its policy entry, run config and counters: no critics,
optimisers or replay buffer), which `zenav eval --checkpoint DIR/policy.pt` reads like a latest.pt.

`policy.json` says what the policy expects and returns: the lidar sectors (count, field of view,
beams they were taken from, range maximum and scaling), the goal distance and bearing scaling,
the last-command scaling, the action scaling to v and w, the robot radius and control period it
was trained with, and the SHA-256 of the training config.
"""

from __future__ import annotations

import hashlib
import json
import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from zenav.deploy.robot.runtime import FORMAT, FORMAT_VERSION, POLICY_JSON

ONNX_FILE = "policy.onnx"
TORCHSCRIPT_FILE = "policy.torchscript.pt"
CHECKPOINT_FILE = "policy.pt"
OPSET = 17


def config_digest(config: dict[str, Any]) -> str:
    """SHA-256 of the run config as canonical JSON (sorted keys, no spaces)."""
    return hashlib.sha256(json.dumps(config, sort_keys=True, separators=(",", ":"), default=str).encode()).hexdigest()


def _layers(network) -> tuple[list[tuple[np.ndarray, np.ndarray]], tuple[np.ndarray, np.ndarray]]:
    """(hidden [(W, b)...], head (W, b)) of a GaussianActor or DeterministicActor."""
    from torch import nn

    hidden, expect_linear = [], True
    for module in network.trunk:
        if isinstance(module, nn.Linear) and expect_linear:
            hidden.append((module.weight.detach().numpy().copy(), module.bias.detach().numpy().copy()))
            expect_linear = False
        elif isinstance(module, nn.ReLU) and not expect_linear:
            expect_linear = True
        else:
            raise ValueError(f"cannot export an actor trunk with {type(module).__name__} at this position")
    head = getattr(network, "fc_mean", None) or getattr(network, "fc_mu", None)
    if head is None:
        raise ValueError(f"cannot export {type(network).__name__}: no fc_mean/fc_mu head")
    return hidden, (head.weight.detach().numpy().copy(), head.bias.detach().numpy().copy())


def onnx_model(network, obs_dim: int, act_dim: int, doc: str = ""):
    """The greedy actor as an ONNX ModelProto (opset 17)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    hidden, head = _layers(network)
    nodes, inits = [], []
    x = "obs"
    for i, (w, b) in enumerate(hidden):
        inits += [numpy_helper.from_array(w.astype(np.float32), f"hidden{i}.weight"),
                  numpy_helper.from_array(b.astype(np.float32), f"hidden{i}.bias")]
        nodes.append(helper.make_node("Gemm", [x, f"hidden{i}.weight", f"hidden{i}.bias"], [f"h{i}"], transB=1))
        nodes.append(helper.make_node("Relu", [f"h{i}"], [f"r{i}"]))
        x = f"r{i}"
    inits += [numpy_helper.from_array(head[0].astype(np.float32), "head.weight"),
              numpy_helper.from_array(head[1].astype(np.float32), "head.bias")]
    nodes.append(helper.make_node("Gemm", [x, "head.weight", "head.bias"], ["pre_tanh"], transB=1))
    nodes.append(helper.make_node("Tanh", ["pre_tanh"], ["action"]))
    graph = helper.make_graph(
        nodes, "zenav_greedy_actor",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", obs_dim])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", act_dim])], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="zenav",
                              doc_string=doc)
    model.ir_version = 8  # readable by every ONNX Runtime since 1.10
    onnx.checker.check_model(model)
    return model


class _Greedy:
    """A torch module computing network.greedy(obs) (built lazily: torch is imported only here)."""

    @staticmethod
    def wrap(network):
        import torch

        class Greedy(torch.nn.Module):
            def __init__(self, net) -> None:
                super().__init__()
                self.net = net

            def forward(self, obs: torch.Tensor) -> torch.Tensor:
                return self.net.greedy(obs)

        return Greedy(network).eval()


def policy_json(policy, run_config: dict[str, Any], env, files: dict[str, str]) -> dict[str, Any]:
    counters = run_config.get("counters", {}) or {}
    config = {k: v for k, v in run_config.items() if k not in ("counters", "algo")}
    return {
        "format": FORMAT, "format_version": FORMAT_VERSION,
        "files": files,
        "input": {"name": "obs", "shape": ["batch", policy.obs_dim], "dtype": "float32",
                  "layout": [f"lidar sector {i}" for i in range(env.num_sectors)]
                  + ["goal distance", "goal bearing", "last v", "last w"]},
        "output": {"name": "action", "shape": ["batch", policy.act_dim], "dtype": "float32", "range": [-1.0, 1.0],
                   "layout": ["v command", "w command"]},
        "observation": {
            "lidar": {"num_sectors": env.num_sectors, "num_beams": env.num_beams, "fov_deg": env.fov_deg,
                      "centre": "heading, beams counter-clockwise from -fov/2 to +fov/2 inclusive",
                      "reduce": "minimum over the sector's beams", "range_max": env.range_max,
                      "scaling": "range / range_max (no return reads range_max, so 1.0)"},
            "goal_distance": {"scale": env.distance_scale, "scaling": "min(distance / scale, 1)"},
            "goal_bearing": {"scale": math.pi, "scaling": "wrap(atan2(dy, dx) - yaw) / pi, in [-1, 1]"},
            "last_v": {"scale": env.v_max, "scaling": ("v / v_max of the executed velocity (the odometry's twist)"
                                                       if env.accel_limits else "v / v_max of the last command")},
            "last_w": {"scale": env.w_max, "scaling": ("w / w_max of the executed velocity (the odometry's twist)"
                                                       if env.accel_limits else "w / w_max of the last command")},
            "clip": [-1.0, 1.0],
        },
        "action": {"v_max": env.v_max, "w_max": env.w_max,
                   "v": "(action[0] + 1) / 2 * v_max, in [0, v_max] m/s",
                   "w": "action[1] * w_max, in [-w_max, w_max] rad/s (positive: counter-clockwise)"},
        "robot": {"radius": env.robot_radius, "goal_tolerance": env.goal_tolerance, "control_period_s": env.dt,
                  "kinematics": ("unicycle; the executed (v, w) ramps towards the command at the acceleration limits"
                                 if env.accel_limits else "unicycle, constant (v, w) over each control period"),
                  # the robot model the policy trained with: the drive loop and sim-robot run the same one
                  "dynamics": {"accel_limits": env.accel_limits, "lin_accel": env.lin_accel, "lin_decel": env.lin_decel,
                               "ang_accel": env.ang_accel, "ang_decel": env.ang_decel}},
        "training": {"algo": run_config.get("algo"), "hidden": list(policy.hidden), "policy_version": policy.version,
                     "env_steps": counters.get("env_steps"), "map": env.map, "reward": env.reward,
                     "config_sha256": config_digest(config)},
    }


def actor_checkpoint(checkpoint: str | Path, out: str | Path) -> Path:
    """Write the checkpoint's actor alone to `out` (a file): the policy entry, algo, run config and
    counters of a learner checkpoint or policy snapshot, which `load_policy` reads like the original."""
    import torch

    from zenav.common.policy_file import POLICY_KEY, read_checkpoint

    path = Path(checkpoint)
    ckpt = read_checkpoint(path / "latest.pt" if path.is_dir() else path)
    if POLICY_KEY not in ckpt:
        raise ValueError(f"{checkpoint}: no policy entry in this checkpoint")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp")
    torch.save({key: ckpt[key] for key in (POLICY_KEY, "algo", "counters", "config") if key in ckpt}, tmp)
    tmp.replace(out)
    return out


def export(checkpoint: str | Path, out: str | Path, torchscript: bool = True) -> dict[str, Any]:
    """Write policy.onnx (+ policy.torchscript.pt), policy.pt (the actor alone) and policy.json to `out`;
    returns the policy.json dict."""
    import onnx
    import torch

    from zenav.actors.evaluate import eval_env_config, load_policy

    policy, run_config = load_policy(checkpoint)
    env = eval_env_config(run_config, str((run_config.get("env") or {}).get("map", "train")))
    if policy.obs_dim != env.num_sectors + 4:
        raise ValueError(f"the checkpoint's policy takes {policy.obs_dim} values, its env gives {env.num_sectors + 4}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = {"onnx": ONNX_FILE}
    network = policy.torch_network()
    onnx.save(onnx_model(network, policy.obs_dim, policy.act_dim,
                         doc=f"zenav greedy {run_config.get('algo')} actor, see {POLICY_JSON}"), str(out / ONNX_FILE))
    if torchscript:
        greedy = _Greedy.wrap(network)
        with warnings.catch_warnings():  # torch 2.13 marks jit.trace deprecated; it is what TorchScript users load
            warnings.simplefilter("ignore")
            traced = torch.jit.trace(greedy, torch.zeros(1, policy.obs_dim))
            traced.save(str(out / TORCHSCRIPT_FILE))
        files["torchscript"] = TORCHSCRIPT_FILE
    actor_checkpoint(checkpoint, out / CHECKPOINT_FILE)
    files["checkpoint"] = CHECKPOINT_FILE
    meta = policy_json(policy, run_config, env, files)
    (out / POLICY_JSON).write_text(json.dumps(meta, indent=1) + "\n")
    return meta


def torch_greedy(checkpoint: str | Path):
    """(a function obs -> greedy actions with the checkpoint's torch policy, the policy) for comparisons."""
    import torch

    from zenav.actors.evaluate import load_policy

    policy, _ = load_policy(checkpoint)
    network = policy.torch_network()

    def run(obs: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            return network.greedy(torch.from_numpy(np.ascontiguousarray(obs, np.float32))).numpy()

    return run, policy

