"""The keeper of a local Ray cluster: ``python ray_head.py RAY_EXE [ray start options]``.

Run as a script in a session of its own (standard library only, so it starts in milliseconds and
imports nothing of the package). It starts ``ray start --head --block`` with a temporary
directory of its own, and on SIGTERM, or when Ray ends, it asks Ray to stop, ends every process
left in its session and removes the directory: Ray's processes inherit the session, ``ray start
--block`` does not end them all when a SIGTERM arrives while it is still starting, and a cluster
in Ray's default directory would leave the address file that makes a later ``ray.init()``
connect to it. :func:`hdd_rro_env.harnesses.parallel.ray_session` starts it with a
parent-death signal, so a SIGKILL of the command that wanted the cluster ends the cluster too.
"""

import os
import shutil
import signal
import subprocess
import sys
import tempfile

GRACE_S = 5.0  # for `ray start --block` to stop its processes itself


def _session() -> list[int]:
    """The other live processes of this session (this process leads it)."""
    me, out = os.getpid(), []
    for d in os.listdir("/proc"):
        if d.isdigit() and int(d) != me:
            try:
                with open(f"/proc/{d}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[3]) == me and fields[0] != "Z":
                out.append(int(d))
    return out


head = None
temp_dir = None


def stop(*_) -> None:
    if head is not None and head.poll() is None:
        head.terminate()
        try:
            head.wait(timeout=GRACE_S)
        except subprocess.TimeoutExpired:
            pass
    for pid in _session():
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    if temp_dir is not None:
        shutil.rmtree(temp_dir, ignore_errors=True)
    os._exit(head.returncode if head is not None and head.returncode is not None and
              head.returncode >= 0 else 0)


if __name__ == "__main__":
    signal.signal(signal.SIGTERM, stop)  # before the cluster starts: a signal then leaves nothing behind
    temp_dir = tempfile.mkdtemp(prefix="hdd-rro-ray-")  # short: Ray's socket paths live under it
    head = subprocess.Popen([sys.argv[1], "start", "--head", "--block", f"--temp-dir={temp_dir}", *sys.argv[2:]],
                            stdin=subprocess.DEVNULL)
    head.wait()
    stop()
