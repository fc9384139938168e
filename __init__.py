"""physkel: physics-checked skeleton tracking. Three layers, one import direction:

- physkel.dynamics: the core (frames, layouts, body model, kernels, calibration, online and offline
  correction); imports nothing else of physkel's.
- physkel.drivers: adapters that produce dynamics' frames (recorded files, OpenNI2, USB).
- physkel.service: physkel's own bytes on the wire and on disk (protocol, recording, replay), the daemon
  and the command line.

The checkout's top-level folders are these packages (pyproject.toml maps them under this one name)."""
__version__ = "0.2.0"
