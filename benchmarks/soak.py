"""Soak under attack: the daemon replays the bundled sample in a loop at 10x speed (300 frames/s) for
SECONDS while `physkel record` and `physkel watch` listen and the hostile peer of tests/hostile.py floods
every physkel key (garbage, forged sensors, 10 MB payloads, junk info queries and replies). Every 10 s it
prints the resident memory of the daemon, the recorder and watch (from /proc), and at the end the frames
the daemon published, the frames the recorder kept and the frames lost on the way.

    python benchmarks/soak.py [--seconds 300] [--speed 10] [--no-hostile]

Not part of the test suite (it runs for minutes); tests/test_hostile_network.py is the short version.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "service/samples/Ges01_wavehand.csv"
sys.path.insert(0, str(REPO / "tests"))
from hostile import FORGED_SEQ   # noqa: E402
from service_helpers import endpoint, free_port   # noqa: E402


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=300.0)
    p.add_argument("--speed", type=float, default=10.0)
    p.add_argument("--no-hostile", action="store_true")
    args = p.parse_args()
    port, hostile_port = free_port(), free_port()
    env = {**os.environ, "PHYSKEL_LOGGING_FORMAT": "json", "PYTHONUNBUFFERED": "1"}
    out_dir = Path(tempfile.mkdtemp(prefix="physkel-soak-"))
    logs = {name: open(out_dir / f"{name}.log", "w+") for name in ("daemon", "record", "watch", "hostile")}

    def start(name, *cmd):
        return subprocess.Popen([sys.executable, *map(str, cmd)], cwd=REPO, env=env, stdout=logs[name],
                                stderr=subprocess.STDOUT if name != "watch" else logs[name], text=True)

    peers = ["--connect", endpoint(port)] + ([] if args.no_hostile else ["--connect", endpoint(hostile_port)])
    daemon = start("daemon", "-m", "physkel", "serve", "--source",
                   f"replay:{SAMPLE}?loop=1&speed={args.speed}&delay=8", "--listen", endpoint(port),
                   "--sensor-id", "soak")
    time.sleep(4.0)
    record = start("record", "-m", "physkel", "record", "-o", out_dir / "soak.physkel", *peers)
    watch = subprocess.Popen([sys.executable, "-m", "physkel", "watch", *peers], cwd=REPO, env=env,
                             stdout=subprocess.DEVNULL, stderr=logs["watch"], text=True)
    hostile = None if args.no_hostile else start(
        "hostile", REPO / "tests/hostile.py", "--listen", endpoint(hostile_port), "--connect", endpoint(port),
        "--sensor", "soak")
    procs = {"daemon": daemon, "record": record, "watch": watch}
    print(f"soak {args.seconds:.0f} s at {args.speed}x, hostile peer {'off' if args.no_hostile else 'on'}; "
          f"logs in {out_dir}")
    print(f"{'t (s)':>6} " + " ".join(f"{name + ' RSS MB':>16}" for name in procs))
    t0 = time.monotonic()
    try:
        while (elapsed := time.monotonic() - t0) < args.seconds:
            for name, proc in procs.items():
                if proc.poll() is not None:
                    raise SystemExit(f"{name} exited with {proc.returncode} after {elapsed:.0f} s")
            print(f"{elapsed:6.0f} " + " ".join(f"{rss_mb(proc.pid):16.1f}" for proc in procs.values()),
                  flush=True)
            time.sleep(min(10.0, max(args.seconds - elapsed, 0.01)))
    finally:
        if hostile is not None:
            hostile.send_signal(signal.SIGTERM)
            hostile.wait(20)
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(20)
        time.sleep(1.0)
        for proc in (record, watch):
            proc.send_signal(signal.SIGTERM)
            proc.wait(20)
    for f in logs.values():
        f.flush()
        f.seek(0)
    daemon_log = [json.loads(line) for line in (out_dir / "daemon.log").read_text().splitlines()]
    published = daemon_log[-1]["frames"]
    from physkel.service.recording import read_physkel_recording

    _, frames = read_physkel_recording(out_dir / "soak.soak.physkel")
    real = [f.seq for f in frames if f.seq != FORGED_SEQ]
    kept = len(set(real))
    sent = (json.loads((out_dir / "hostile.log").read_text().splitlines()[-1])["sent"]
            if hostile is not None else 0)
    watched = json.loads((out_dir / "watch.log").read_text().splitlines()[-1])
    print(f"published {published} frames; recorder kept {kept} ({published - kept} lost, "
          f"{len(real) - kept} duplicated, in order: {real == sorted(real)}); hostile messages sent {sent}; "
          f"watch ignored {watched.get('ignored')}; exit codes daemon {daemon.returncode}, record "
          f"{record.returncode}, watch {watch.returncode}")


if __name__ == "__main__":
    main()
