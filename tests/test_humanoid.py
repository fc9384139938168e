"""The bridges' bone math without any process: quaternion and Unity Euler conversions, and a person
standing in the T-pose facing Unity's forward gives identity local rotations (the rest of VRM's
normalised bones), mirrored or not."""
import numpy as np
import pytest

from physkel.dynamics.api import forward_kinematics
from physkel.dynamics.model import Data
from physkel.dynamics.orientation import Orientation, template
from physkel.service.bridges import humanoid


def test_quaternions_and_matrices_are_inverse():
    rng = np.random.default_rng(1)
    q = rng.normal(size=(500, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    back = humanoid.quaternions(humanoid.matrices(q))
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", back, q)), 1.0, atol=1e-12)
    assert (back[:, 3] >= 0).all()


@pytest.mark.parametrize("pitch", [0.0, 45.0, 89.0, -60.0])
def test_unity_euler_composes_back(pitch):
    rng = np.random.default_rng(2)
    for yaw, roll in rng.uniform(-180, 180, size=(50, 2)):
        x, y, z = np.radians([pitch, yaw, roll])
        rx = np.array([[1, 0, 0], [0, np.cos(x), -np.sin(x)], [0, np.sin(x), np.cos(x)]])
        ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
        rz = np.array([[np.cos(z), -np.sin(z), 0], [np.sin(z), np.cos(z), 0], [0, 0, 1]])
        e = humanoid.unity_euler((ry @ rx @ rz)[None])[0]
        assert ((0 <= e) & (e < 360)).all()
        np.testing.assert_allclose(e, np.array([pitch, yaw, roll]) % 360, atol=1e-7)


def t_pose(layout):
    """Joints (J, 3) of the template body standing in the T-pose facing the sensor's +z (Unity's forward)."""
    model = template(layout)
    lay = model.layout
    P = forward_kinematics(model, Data(model), model.neutral()).copy()     # x anterior, y up, z right
    for side, sign in (("Left", -1.0), ("Right", 1.0)):
        chain = [lay.index(n) for n in (f"Shoulder{side}", f"Elbow{side}", f"Wrist{side}", f"Hand{side}")
                 if n in lay.names]
        for a, b in zip(chain, chain[1:]):
            P[b] = P[a] + (0.0, 0.0, sign * model.bone_length[b])
        for n, parent in ((f"HandTip{side}", f"Hand{side}"), (f"Thumb{side}", f"Wrist{side}")):
            if n in lay.names:
                P[lay.index(n)] = P[lay.index(parent)] + (0.0, 0.0, sign * 0.04)
    return P @ humanoid.FACING.T + (0.0, 0.0, 2.5)


@pytest.mark.parametrize("mirror", [False, True])
def test_a_t_pose_gives_identity_local_rotations(mirror):
    P = t_pose("kinect_v2")
    orient = Orientation("kinect_v2").measured(P, np.ones(len(P), np.bool_), P)
    sk = humanoid.skeleton("kinect_v2")
    pose = humanoid.pose(sk, P, orient, mirror)
    angles = np.degrees(2 * np.arccos(np.clip(humanoid.quaternions(pose.local)[:, 3], -1, 1)))
    assert len(angles) == 19 and angles.max() < 3.0, dict(zip(sk.names, angles.round(2)))  # hips included
