"""Calibration of a person's body model from what the sensor measured: stature from the leg bones, and the
mass used when nobody says."""
from __future__ import annotations

import numpy as np

from . import anthropometry as anthro
from .layouts import Layout

DEFAULT_MASS = 70.0   # kg, when neither the config nor the user says (an adult's typical mass)

LEG = {"kinect_v2": ("Knee", "Ankle"), "kinect_v1": ("Knee", "Ankle"), "nite2": ("Knee", "Foot")}


def estimated_height(layout: Layout, lengths: np.ndarray) -> float:
    """Stature from the measured thigh and shank (the long bones every sensor places most consistently)
    over their stature fractions in the template; 1.70 m if the legs were never seen."""
    template = anthro.TEMPLATES[layout.name]
    measured = unit = 0.0
    for name in layout.names:
        if any(name.replace(side, "") in LEG[layout.name] for side in ("Left", "Right")):
            k = layout.index(name)
            if np.isfinite(lengths[k]):
                parent = layout.names[layout.parents[k]]
                measured += lengths[k]
                unit += float(np.linalg.norm(np.subtract(template[name], template[parent])))
    return float(np.clip(measured / unit, 1.0, 2.4)) if unit > 0 else 1.70
