"""`common/fastexit.py`: a process left without module teardown still does what a normal exit does first."""

import subprocess
import sys
import textwrap


def test_exit_process_joins_threads_runs_atexit_flushes_logs_and_stdio_and_keeps_the_code(tmp_path):
    log, marker = tmp_path / "child.log", tmp_path / "atexit.txt"
    code = textwrap.dedent(f"""
        import atexit, logging, sys, threading, time
        from zenav.common.fastexit import exit_process

        logging.basicConfig(filename={str(log)!r}, level=logging.INFO)
        logging.getLogger("child").info("logged before the exit")  # kept in the FileHandler's buffer until flushed
        atexit.register(lambda: open({str(marker)!r}, "w").write("atexit ran"))

        def late() -> None:  # a non-daemon thread still working when the main thread exits
            time.sleep(0.3)
            sys.stdout.write("thread finished;")

        threading.Thread(target=late).start()
        sys.stdout.write("no newline, still buffered;")
        exit_process(3)
        sys.stdout.write("never reached")
    """)
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 3, result.stderr
    assert result.stdout == "no newline, still buffered;thread finished;"  # the thread was joined, stdout flushed
    assert marker.read_text() == "atexit ran"
    assert "logged before the exit" in log.read_text()
