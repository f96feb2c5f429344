"""The `zenav export`, `zenav drive` and `zenav sim-robot` subcommands (registered by deploy/cli.py)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable


def _xy(text: str) -> tuple[float, float]:
    try:
        x, y = (float(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y in metres (like 2.5,-1), got {text!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise argparse.ArgumentTypeError(f"goal coordinates must be finite, got {text!r}")
    return x, y


def _ros_flags(p: argparse.ArgumentParser, node_name: str) -> None:
    g = p.add_argument_group("ROS 2 over Zenoh")
    g.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to (repeatable), e.g. the robot's rmw_zenohd router tcp/ROBOT:7447")
    g.add_argument("--listen", action="append", default=[], metavar="ENDPOINT", help="endpoint to listen on (repeatable)")
    g.add_argument("--mode", choices=["peer", "client"], default="peer", help="Zenoh session mode (default: peer)")
    g.add_argument("--zenoh-config", dest="zenoh_config", metavar="FILE.json5", help="Zenoh config file")
    g.add_argument("--domain-id", dest="domain_id", type=int, default=None,
                   help="ROS domain id (default: $ROS_DOMAIN_ID or 0)")
    g.add_argument("--wire", choices=["rmw_zenoh", "bridge"], default="rmw_zenoh",
                   help="rmw_zenoh's keys, attachments and liveliness tokens (default), or zenoh-bridge-ros2dds' "
                        "plain topic keys")
    g.add_argument("--bridge-namespace", dest="bridge_namespace", default="",
                   help="with --wire bridge: the bridge's namespace prefix, if it has one")
    g.add_argument("--node-name", dest="node_name", default=node_name, help=f"ROS node name (default: {node_name})")
    g.add_argument("--scan-topic", dest="scan_topic", default="/scan")
    g.add_argument("--odom-topic", dest="odom_topic", default="/odom")
    g.add_argument("--goal-topic", dest="goal_topic", default="/goal_pose")
    g.add_argument("--cmd-topic", dest="cmd_topic", default="/cmd_vel")


def add_parsers(sub) -> None:
    p = sub.add_parser("export", help="a checkpoint's greedy policy as ONNX + TorchScript + policy.json",
                       description="Export the greedy actor of a learner checkpoint for `zenav drive` (ONNX Runtime) "
                                   "and torch users (TorchScript), with policy.json describing its inputs and outputs.")
    p.add_argument("--checkpoint", required=True, help="a latest.pt, or a run directory")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--no-torchscript", dest="torchscript", action="store_false", help="write only the ONNX file")

    p = sub.add_parser("drive", help="drive a ROS 2 robot (or `zenav sim-robot`) with an exported policy",
                       description="Subscribe /scan, /odom and /goal_pose, publish /cmd_vel from the exported policy "
                                   "(ONNX Runtime, no torch). Zero Twist on stale data, goal reached, Ctrl-C/SIGTERM "
                                   "and internal errors.")
    p.add_argument("--policy", required=True, metavar="DIR", help="the directory `zenav export` wrote")
    p.add_argument("--goal", type=_xy, metavar="X,Y", help="goal in the odometry frame (else: wait for /goal_pose)")
    p.add_argument("--stale", dest="stale_s", type=float, default=0.5,
                   help="stop when the scan or odometry is older than this (s, default 0.5)")
    p.add_argument("--max-linear", dest="max_linear", type=float, help="clamp v (m/s; default: the policy's v_max)")
    p.add_argument("--max-angular", dest="max_angular", type=float, help="clamp |w| (rad/s; default: the policy's w_max)")
    p.add_argument("--goal-tolerance", dest="goal_tolerance", type=float,
                   help="goal reached below this distance (m; default: the policy's)")
    p.add_argument("--scan-yaw", dest="scan_yaw", type=float, default=0.0,
                   help="yaw of the laser frame in the base frame (rad, default 0)")
    p.add_argument("--scan-flipped", dest="scan_flipped", action="store_true", help="the lidar is mounted upside down")
    p.add_argument("--scan-reliable", dest="scan_best_effort", action="store_false",
                   help="subscribe /scan as reliable (default: best effort, the sensor-data QoS)")
    p.add_argument("--once", action="store_true", help="exit when the first goal is reached")
    _ros_flags(p, "zenav_drive")

    p = sub.add_parser("sim-robot", help="zenav's simulator behind ROS 2 topics (/scan, /odom, /cmd_vel) over Zenoh",
                       description="A simulated robot speaking ROS 2 over Zenoh, for trying `zenav drive` without a "
                                   "robot. With --goals N it runs N episodes like `zenav eval` and writes the results.")
    p.add_argument("--map", default="sparse", help="a built-in map (train|validation|sparse|cluttered|rooms|empty, each also X-dynamic) or FILE.yaml (default: sparse)")
    p.add_argument("--goals", type=int, default=0,
                   help="run N episodes from the map's start to its first N goals (default 0: free-running robot)")
    p.add_argument("--speed", type=float, default=1.0, help="times real time (default 1: 10 Hz)")
    p.add_argument("--lockstep", action="store_true",
                   help="step as soon as a command answers the last scan (at most one period later)")
    p.add_argument("--policy", metavar="DIR", help="simulate the robot and lidar this export was trained with")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--wait", dest="wait_s", type=float, default=30.0,
                   help="seconds to wait for a driver before the first episode (default 30)")
    p.add_argument("--out", help="with --goals: directory for episodes.json and summary.json")
    p.add_argument("--odom-frame", dest="odom_frame", default="odom", help="frame of /odom and /goal_pose (default odom)")
    p.add_argument("--base-frame", dest="base_frame", default="base_link", help="odometry child frame (default base_link)")
    p.add_argument("--scan-frame", dest="scan_frame", default="base_scan", help="frame of /scan (default base_scan)")
    _ros_flags(p, "zenav_sim_robot")


def _common(args: argparse.Namespace) -> dict:
    keys = ("connect", "listen", "mode", "zenoh_config", "wire", "bridge_namespace", "node_name", "scan_topic",
            "odom_topic", "goal_topic", "cmd_topic")
    values = {k: getattr(args, k) for k in keys}
    if args.domain_id is not None:
        values["domain_id"] = args.domain_id
    return values


def cmd_export(args: argparse.Namespace) -> int:
    from zenav.deploy.robot.export import export

    meta = export(args.checkpoint, args.out, torchscript=args.torchscript)
    t = meta["training"]
    print(f"{args.out}: {', '.join(meta['files'].values())} and policy.json "
          f"({t['algo']} {t['hidden']}, policy version {t['policy_version']}, {t['env_steps']} env steps, "
          f"config sha256 {t['config_sha256'][:12]})")
    return 0


def cmd_drive(args: argparse.Namespace) -> int:
    from zenav.deploy.robot.drive import DriveConfig, DriveNode

    cfg = DriveConfig(policy=args.policy, goal=args.goal, stale_s=args.stale_s, max_linear=args.max_linear,
                      max_angular=args.max_angular, goal_tolerance=args.goal_tolerance, scan_yaw=args.scan_yaw,
                      scan_flipped=args.scan_flipped, scan_best_effort=args.scan_best_effort, once=args.once,
                      **_common(args))
    return DriveNode(cfg).run()


def cmd_sim_robot(args: argparse.Namespace) -> int:
    from zenav.deploy.robot.sim_robot import SimRobot, SimRobotConfig

    cfg = SimRobotConfig(map=args.map, goals=args.goals, speed=args.speed, lockstep=args.lockstep, seed=args.seed,
                         policy=args.policy, wait_s=args.wait_s, out=args.out, odom_frame=args.odom_frame,
                         base_frame=args.base_frame, scan_frame=args.scan_frame, **_common(args))
    try:
        summary = SimRobot(cfg).run()
    except TimeoutError as err:
        print(f"zenav sim-robot: {err}", file=sys.stderr)
        return 1
    if cfg.goals:
        print(json.dumps({k: summary[k] for k in ("map", "episodes", "counts", "success_rate", "wall_s")}))
    return 0


COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "export": cmd_export, "drive": cmd_drive, "sim-robot": cmd_sim_robot}
