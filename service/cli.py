"""The `physkel` command line: one sub-command per job, each a thin layer over the library."""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path


def _model(args: argparse.Namespace) -> int:
    from physkel.dynamics import body_model
    from physkel.dynamics.urdf import to_urdf

    model = body_model(args.layout, args.height, args.mass, sex=args.sex, inertia=args.inertia)
    text = to_urdf(model)
    if args.output == "-":
        sys.stdout.write(text)
    else:
        with open(args.output, "w") as f:
            f.write(text)
        print(f"wrote {args.output}: {model.layout.name}, {model.nb} bodies, nq={model.nq}, nv={model.nv}, "
              f"mass {model.body_mass.sum():.2f} kg", file=sys.stderr)
    return 0


def _progress(msg: str) -> None:
    print(f"physkel: {msg}", file=sys.stderr, flush=True)


# option -> (section, key) of the configuration it overrides
OVERRIDES = {"height": ("body", "height"), "mass": ("body", "mass"), "alpha": ("detector", "alpha"),
             "source": ("sensor", "source"), "sensor_id": ("sensor", "id"), "listen": ("zenoh", "listen"),
             "connect": ("zenoh", "connect")}


def _config(args: argparse.Namespace, service: bool = False) -> dict:
    """Configuration: file, then the PHYSKEL_* environment, then the command's options (every command);
    long-running commands also set up logging."""
    from physkel.service.config import load

    overrides: dict = {}
    for option, (section, key) in OVERRIDES.items():
        value = getattr(args, option, None)
        if value is not None and value != []:
            overrides.setdefault(section, {})[key] = value
    config = load(args.config, overrides, environ=os.environ)
    if service:
        from physkel.service.logs import setup

        setup(config["logging"]["level"], config["logging"]["format"])
    return config


def _correct(args: argparse.Namespace) -> int:
    """One file as before (exit 2 with one line if it is bad); several files or a folder as a batch into
    the folder -o (exit 1 if any file was skipped, 0 if all were written)."""
    from physkel.service import batch

    config = _config(args)
    if args.mode == "online":
        # compiled (first run) or loaded once, here, before any worker forks: with a line that says so
        from physkel.dynamics import warm_up
        from physkel.service.progress import KernelProgress

        warm_up(KernelProgress(), library=False)
    out = Path(args.output)
    if len(args.input) == 1 and not Path(args.input[0]).is_dir() and not out.is_dir():
        t0 = time.perf_counter()
        r = batch.correct_file(args.input[0], out, config, args.mode, note=_progress)
        _progress(f"wrote {r.frames} frames to {out} in {r.write_s:.2f} s "
                  f"({r.frames / (time.perf_counter() - t0):,.0f} frames/s overall)")
        return 0
    if out.exists() and not out.is_dir():
        raise ValueError(f"-o {out}: several inputs need a folder to write into, and this is a file")
    files = batch.expand(args.input)
    if not files:
        raise ValueError(f"no files to correct in {' '.join(args.input)}")
    if args.jobs is not None and args.jobs < 1:
        raise ValueError(f"--jobs {args.jobs}: expected 1 or more")
    jobs = max(1, min(args.jobs or os.cpu_count() or 1, len(files)))
    summary = batch.run(files, out, config, args.mode, jobs)
    _progress(batch.describe(summary, args.mode, jobs))
    return 1 if summary.failed else 0


def _analyze(args: argparse.Namespace) -> int:
    from physkel.service.config import settings
    from physkel.service.report import write_report

    from physkel.service.batch import read_input

    config = _config(args)
    rec = read_input(args.input)
    summary = write_report(rec, args.output, settings(config), source=str(args.input))
    _progress(summary)
    return 0


SAMPLE = Path(__file__).resolve().parent / "samples" / "Ges01_wavehand.csv"


def _warm_helper() -> tuple[Path, "subprocess.Popen"] | None:
    """The kernels' second compiling process (dynamics.warm's: `python -m physkel.dynamics.warm FOLDER
    PID`), started before this process imports numba and the kernels' modules (half a second), so that on
    a first start both cores compile from the first moment; dynamics.warm.begin takes it over, or stops it
    when the kernels are cached (it exits by itself then too). None on one core."""
    import shutil
    import subprocess
    import tempfile

    if (os.cpu_count() or 1) < 2:
        return None
    folder = Path(tempfile.mkdtemp(prefix="physkel-warm-"))
    try:
        return folder, subprocess.Popen([sys.executable, "-m", "physkel.dynamics.warm", str(folder), str(os.getpid())],
                                        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                        stderr=subprocess.DEVNULL)
    except OSError:
        shutil.rmtree(folder, ignore_errors=True)
        return None         # then the daemon starts it, as any warm-up does


def _serve(args: argparse.Namespace) -> int:
    helper = _warm_helper()
    try:
        from physkel.service.daemon import serve

        config = _config(args, service=True)
    except BaseException:
        if helper is not None:
            import shutil

            helper[1].kill()
            shutil.rmtree(helper[0], ignore_errors=True)
        raise
    return serve(config, helper)


def _demo(args: argparse.Namespace) -> int:
    args.source = f"replay:{SAMPLE}?loop=1"
    return _serve(args)


def _record(args: argparse.Namespace) -> int:
    from physkel.service.record import record

    return record(_config(args, service=True), args.output, args.key, args.duration)


def _watch(args: argparse.Namespace) -> int:
    from physkel.service.watch import watch

    return watch(_config(args, service=True), args.key, args.duration)


def _view(args: argparse.Namespace) -> int:
    from physkel.service.config import _sensor_id
    from physkel.service.view.server import parse_http, view

    parse_http(args.http)                       # a bad --http is one line before anything starts
    if args.view_sensor != "*":
        try:
            _sensor_id(args.view_sensor)
        except ValueError as e:
            raise ValueError(f"--sensor-id: {e}") from None
    return view(_config(args, service=True), args.view_sensor, args.http)


def _bridge(args: argparse.Namespace) -> int:
    from physkel.service.bridges import runner

    return runner(args.bridge)(_config(args, service=True), args)


def bridge_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--sensor-id", help="sensor whose frames to bridge (default: the config's)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="Zenoh endpoint of the daemon or a router (default: where a local daemon listens)")
    p.add_argument("--config", help="TOML configuration file (see config/default.toml)")


def describe_sensors() -> list[str]:
    """One line per supported sensor on the USB bus (what opens it, what is missing), then OpenNI2's,
libfreenect's and the webcams' view."""
    from physkel.drivers import usb as usb_driver

    found = usb_driver.scan()
    lines = [f"{f.name} {f.vendor:04x}:{f.product:04x} ({f.role}) on bus {f.bus} port "
             f"{'.'.join(map(str, f.ports)) or '?'}: " +
             ("can be opened by " + f.driver if f.openable else
              "cannot be opened: " + ("; ".join(f.missing) or f.note)) for f in found]
    if not found:
        lines.append("no supported sensor on the USB bus" + (f" ({found.note})" if found.note else ""))
    try:
        from physkel.drivers import openni2

        with openni2.OpenNI2() as ni:
            devices = ni.devices()
        lines += [f"OpenNI2 device {d.uri}: {d.vendor} {d.name}" for d in devices] or ["OpenNI2: no devices"]
    except (ImportError, OSError, RuntimeError, ValueError) as e:
        lines.append(f"OpenNI2: {e}")
    from physkel.drivers import freenect
    from physkel.drivers.vision.sources import webcams

    try:
        kinects = freenect.devices()
        lines += [f"libfreenect device freenect:{d.index}" + (f" (serial {d.serial})" if d.serial else "") +
                  ": Kinect v1 colour + depth, skeletons by the image tracker" for d in kinects] or \
            ["libfreenect: no Kinect v1"]
    except freenect.FreenectError as e:
        lines.append(f"libfreenect: {e}")
    lines += [f"webcam {dev} ({name}): skeletons by the image tracker (--source webcam:{dev})"
              for dev, name in webcams()] or ["webcams: none (/dev/video*)"]
    return lines


def _devices(args: argparse.Namespace) -> int:
    print("\n".join(describe_sensors()))
    return 0


def _motor(args: argparse.Namespace) -> int:
    from physkel.drivers.usb import KinectMotor

    with KinectMotor() as motor:
        if args.command == "tilt":
            print(f"tilt set to {motor.set_tilt(args.degrees):.1f} deg")
        else:
            motor.set_led(args.name)
        state = motor.read_state()
        print(f"accelerometer {state.accel.round(3).tolist()} g, tilt {state.tilt_deg:.1f} deg")
    return 0


def zenoh_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on (repeatable; replaces the config's)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="Zenoh router or peer to connect to (repeatable; replaces the config's)")
    p.add_argument("--config", help="TOML configuration file (see config/default.toml)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="physkel", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("model", help="write the body model as URDF (for Pinocchio, MuJoCo, RViz)")
    p.add_argument("--layout", default="kinect_v2", choices=["kinect_v2", "kinect_v1", "nite2"])
    p.add_argument("--height", type=float, default=1.75, help="stature in metres")
    p.add_argument("--mass", type=float, default=70.0, help="body mass in kg")
    p.add_argument("--sex", default="male", choices=["male", "female"], help="de Leva table to use")
    p.add_argument("--inertia", default="de_leva", choices=["de_leva", "cylinder"])
    p.add_argument("-o", "--output", default="-", help="URDF file to write ('-' for stdout)")
    p.set_defaults(run=_model)

    def body_options(p):
        p.add_argument("--height", type=float, help="stature in metres (default: from the bone lengths)")
        p.add_argument("--mass", type=float, help="body mass in kg (default: 70)")
        p.add_argument("--alpha", type=float, help="detector threshold: mean + alpha * std")
        p.add_argument("--config", help="TOML configuration file (see config/default.toml)")

    p = sub.add_parser("correct", help="detect and repair recordings; write physkel recordings",
                       epilog="exit status: 0 every file written; 1 some files skipped (each named on one line, "
                              "the others written); 2 bad options or configuration, or a single input file "
                              "that cannot be read")
    p.add_argument("input", nargs="+", help="recordings or folders of them: NTU .skeleton, LabanotationSuite/"
                                            "PRECOG .csv, MSR Action3D, BVH, or physkel recordings")
    p.add_argument("-o", "--output", required=True,
                   help="physkel recording to write; with several inputs or a folder, the folder to write "
                        "<name>.physkel files into")
    p.add_argument("-j", "--jobs", type=int, help="files corrected in parallel (default: the number of cores)")
    p.add_argument("--mode", choices=["offline", "online"], default="offline")
    body_options(p)
    p.set_defaults(run=_correct)

    p = sub.add_parser("analyze", help="report torques, thresholds and repairs of a recording (PNG or HTML)")
    p.add_argument("input")
    p.add_argument("-o", "--output", required=True, help="report.png or report.html")
    body_options(p)
    p.set_defaults(run=_analyze)

    for name, run, text in (("serve", _serve, "the daemon: correct frames from a source and publish them over "
                                                "Zenoh"),
                            ("demo", _demo, "serve the bundled sample recording in a loop (no sensor needed)")):
        p = sub.add_parser(name, help=text)
        if name == "serve":
            p.add_argument("--source", help="auto | replay:PATH[?speed=S&loop=1&delay=D] | openni2:[URI] | freenect[:INDEX] | "
                                            "webcam[:/dev/videoN] | video:PATH[?fps=F&loop=1] (default: the config's)")
        p.add_argument("--sensor-id", help="sensor name in the key expressions (default: the config's)")
        zenoh_options(p)
        p.set_defaults(run=run)

    p = sub.add_parser("record", help="subscribe and write a physkel recording (flushed per frame)")
    p.add_argument("-o", "--output", required=True)
    p.add_argument("--key", default="physkel/*/frames", help="key expression to record")
    p.add_argument("--duration", type=float, help="stop after this many seconds (default: until SIGTERM)")
    zenoh_options(p)
    p.set_defaults(run=_record)

    p = sub.add_parser("devices", help="list supported sensors on the USB bus, OpenNI2's and libfreenect's devices "
                                       "and webcams")
    p.set_defaults(run=_devices)
    p = sub.add_parser("tilt", help="tilt a Kinect v1's motor (degrees, within +-31)")
    p.add_argument("degrees", type=float)
    p.set_defaults(run=_motor)
    p = sub.add_parser("led", help="set a Kinect v1's LED")
    p.add_argument("name", choices=list(__import__("physkel.drivers.usb", fromlist=["LEDS"]).LEDS))
    p.set_defaults(run=_motor)

    p = sub.add_parser("watch", help="live terminal view of the sensors being served")
    p.add_argument("--key", default="physkel/*", help="key expression prefix to watch")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    zenoh_options(p)
    p.set_defaults(run=_watch)

    p = sub.add_parser("view", help="web page of the live skeletons (3D, raw beside corrected, torques, status)")
    p.add_argument("--sensor-id", dest="view_sensor", default="*", help="sensor to show (default: every one)")
    p.add_argument("--http", default="127.0.0.1:8080", metavar="HOST:PORT",
                   help="where the page is served (default 127.0.0.1:8080: this machine only)")
    zenoh_options(p)
    p.set_defaults(run=_view)

    from physkel.service.bridges import add_parsers

    p = sub.add_parser("bridge", help="send the corrected skeletons on to other apps: avatars (VMC, VRChat, "
                                      "SteamVR) and ROS 2")
    add_parsers(p.add_subparsers(dest="bridge", required=True, metavar="KIND"), _bridge, bridge_options)
    return parser


def main(argv: list[str] | None = None) -> int:
    if (sys.argv[1:] if argv is None else argv)[:1] in (["serve"], ["demo"]):
        # before numpy starts its threads: a stop signal must reach only the daemon's signal thread
        import signal

        signal.pthread_sigmask(signal.SIG_BLOCK, (signal.SIGTERM, signal.SIGINT, signal.SIGHUP))
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except (ValueError, OSError, LookupError) as e:
        print(f"physkel {args.command}: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
