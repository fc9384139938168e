"""Rigid-body dynamics of the tracked human body: layouts, the anthropometric Model, and numba kernels
for forward kinematics, RNEA, ABA and CRBA with a Pinocchio-compatible free-flyer convention."""
from .api import (aba, aba_batch, aba_unchecked, crba, forward_kinematics, forward_kinematics_batch, momentum,
                  rnea, rnea_batch, rnea_unchecked)
from .layouts import LAYOUTS, Layout, get_layout
from .model import Data, Model, body_model, measured_bone_lengths
from .warm import warm_up

__all__ = ["LAYOUTS", "Layout", "get_layout", "Model", "Data", "body_model", "measured_bone_lengths",
           "rnea", "rnea_unchecked", "aba", "aba_unchecked", "crba", "forward_kinematics", "momentum",
           "rnea_batch", "aba_batch", "forward_kinematics_batch", "warm_up"]
