"""From BlazePose's 33 landmarks (image pixels, visibility, metric "world" landmarks) to a Kinect v2 skeleton
in metres in the Kinect camera frame: x to the sensor's left, y up, z away from the sensor (so a person
facing the sensor has ShoulderLeft.x < ShoulderRight.x, as in every Kinect recording we read).

Joints. Each of the 25 kinect_v2 joints is a fixed weighted mean of landmarks (MP_TO_KINECT), taken after
lifting to 3-D, so derived joints are where their landmarks put them:
- one to one: shoulders, elbows, wrists, hips, knees, ankles; Head = mid-ears (the Kinect's head joint is
  the head's centre, not the nose); Foot = the foot-index (toe) landmark, as the Kinect's foot joint is
  towards the toes;
- SpineBase = mid-hips; SpineShoulder = mid-shoulders; SpineMid = half way between them;
  Neck = half way from SpineShoulder to the mouth's centre (the Kinect's neck joint sits between the
  shoulder line and the head);
- HandLeft/Right = mean of wrist, index and pinky knuckles (the palm's centre, the Kinect's hand joint);
  HandTip = the wrist pushed on through the knuckles' midpoint to twice that distance (finger length is
  about the palm's, Kinect's hand tip is the finger tips); Thumb = the wrist pushed through BlazePose's
  thumb knuckle to 1.5 times that distance (towards the thumb tip, where the Kinect puts its thumb).

Lifting with registered depth (`lift_depth`): the torso's depth is the median of the valid depth pixels
in a window around both shoulders and hips; every landmark expects the torso's depth plus its own depth
offset from the model's metric landmarks, and takes the median of the window's valid pixels within
DEPTH_TOLERANCE of that expectation (so a window that straddles the body's edge uses the body's pixels,
not the wall behind, and holes are skipped). With too few such pixels the landmark keeps the expected
depth and is marked not measured. Depth sees the body's front surface: joints are pushed SURFACE_OFFSET
behind it (Shotton et al., CVPR 2011, push the Kinect's own surface proposals back by 0.039 m).

Lifting without depth (`lift_prior`): the model's metric landmarks, scaled so that the trunk (mid-hips to
mid-shoulders) is TRUNK_SHARE of the prior stature (0.818 - 0.530 of stature between shoulder and hip
heights, Drillis & Contini 1966 as tabulated in Winter's Biomechanics), are placed by the translation
whose perspective projection best fits the landmarks in the image (linear least squares, visibility-
weighted).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from physkel.dynamics.numba_cache import configure

configure()

N_LANDMARKS = 33       # BlazePose GHUM topology
# BlazePose landmark indices used here
NOSE, L_EAR, R_EAR, MOUTH_L, MOUTH_R = 0, 7, 8, 9, 10
L_SHOULDER, R_SHOULDER, L_ELBOW, R_ELBOW, L_WRIST, R_WRIST = 11, 12, 13, 14, 15, 16
L_PINKY, R_PINKY, L_INDEX, R_INDEX, L_THUMB, R_THUMB = 17, 18, 19, 20, 21, 22
L_HIP, R_HIP, L_KNEE, R_KNEE, L_ANKLE, R_ANKLE = 23, 24, 25, 26, 27, 28
L_FOOT_INDEX, R_FOOT_INDEX = 31, 32
TORSO = np.array([L_SHOULDER, R_SHOULDER, L_HIP, R_HIP], dtype=np.int64)

SURFACE_OFFSET = 0.039     # m behind the depth surface
DEPTH_TOLERANCE = 0.30     # m: depth pixels farther than this from a landmark's expected depth are not its
WINDOW = 3                 # pixels either side of a landmark: a 7 x 7 window
MIN_PIXELS = 4             # valid pixels a window needs for a measured depth
TRUNK_SHARE = 0.818 - 0.530


def _weights() -> np.ndarray:
    """(25, 33): kinect_v2 joint k = sum_i W[k, i] * landmark i (rows sum to 1; see the module docstring)."""
    w = np.zeros((25, N_LANDMARKS))

    def mean(k, *landmarks):
        for i in landmarks:
            w[k, i] += 1.0 / len(landmarks)

    hips, shoulders = (L_HIP, R_HIP), (L_SHOULDER, R_SHOULDER)
    mean(0, *hips)                                                  # SpineBase
    mean(1, *hips, *shoulders)                                      # SpineMid
    for i in shoulders:                                             # Neck: half way to the mouth
        w[2, i] += 0.25
    for i in (MOUTH_L, MOUTH_R):
        w[2, i] += 0.25
    mean(3, L_EAR, R_EAR)                                           # Head
    for k, lm in ((4, L_SHOULDER), (5, L_ELBOW), (6, L_WRIST), (8, R_SHOULDER), (9, R_ELBOW), (10, R_WRIST),
                  (12, L_HIP), (13, L_KNEE), (14, L_ANKLE), (15, L_FOOT_INDEX),
                  (16, R_HIP), (17, R_KNEE), (18, R_ANKLE), (19, R_FOOT_INDEX)):
        w[k, lm] = 1.0
    mean(7, L_WRIST, L_INDEX, L_PINKY)                              # HandLeft
    mean(11, R_WRIST, R_INDEX, R_PINKY)                             # HandRight
    mean(20, *shoulders)                                            # SpineShoulder
    for k, wrist, index, pinky in ((21, L_WRIST, L_INDEX, L_PINKY), (23, R_WRIST, R_INDEX, R_PINKY)):
        w[k, wrist] = -1.0                                          # HandTip = wrist + 2 (knuckles - wrist)
        w[k, index] = w[k, pinky] = 1.0
    for k, wrist, thumb in ((22, L_WRIST, L_THUMB), (24, R_WRIST, R_THUMB)):
        w[k, wrist], w[k, thumb] = -0.5, 1.5                        # Thumb = wrist + 1.5 (knuckle - wrist)
    return w


MP_TO_KINECT = _weights()


@njit(cache=True)
def _median(buf, n):
    """Median of buf[:n] (n >= 1), sorting it in place (insertion sort: n is at most a few hundred)."""
    for i in range(1, n):
        x = buf[i]
        j = i - 1
        while j >= 0 and buf[j] > x:
            buf[j + 1] = buf[j]
            j -= 1
        buf[j + 1] = x
    return buf[n // 2] if n % 2 else 0.5 * (buf[n // 2 - 1] + buf[n // 2])


@njit(cache=True)
def _window_median(depth, u, v, lo, hi, buf):
    """Median (m) of the depth pixels (mm, 0 = none) within WINDOW of (u, v) lying in [lo, hi] m; 0.0 if
    fewer than MIN_PIXELS. `buf` is scratch of at least (2 WINDOW + 1)^2."""
    h, w = depth.shape
    cu, cv = int(u + 0.5), int(v + 0.5)
    n = 0
    for y in range(cv - WINDOW, cv + WINDOW + 1):
        if y < 0 or y >= h:
            continue
        for x in range(cu - WINDOW, cu + WINDOW + 1):
            if x < 0 or x >= w:
                continue
            d = depth[y, x]
            if d == 0:
                continue
            z = d * 0.001
            if lo <= z <= hi:
                buf[n] = z
                n += 1
    if n < MIN_PIXELS:
        return 0.0
    return _median(buf, n)


@njit(cache=True)
def lift_depth(px, world, depth, intr, out, measured, buf):
    """Landmarks px (33, 2) pixels and world (33, 3) (BlazePose: x right, y down, z away, metres) with a
    registered depth image (H, W) uint16 mm -> out (33, 3) metres in the Kinect frame; measured (33,) True
    where the depth image gave the landmark's depth. intr = (fx, fy, cx, cy); buf scratch of at least
    4 (2 WINDOW + 1)^2. Returns False (out untouched) when the torso has no depth (then use lift_prior)."""
    fx, fy, cx, cy = intr[0], intr[1], intr[2], intr[3]
    n = 0
    wz = 0.0
    for j in range(4):
        i = TORSO[j]
        wz += world[i, 2] * 0.25
        cu, cv = int(px[i, 0] + 0.5), int(px[i, 1] + 0.5)
        h, w = depth.shape
        for y in range(cv - WINDOW, cv + WINDOW + 1):
            for x in range(cu - WINDOW, cu + WINDOW + 1):
                if 0 <= y < h and 0 <= x < w and depth[y, x] != 0 and n < buf.shape[0]:
                    buf[n] = depth[y, x] * 0.001
                    n += 1
    if n < MIN_PIXELS:
        return False
    z_torso = _median(buf, n)
    for i in range(px.shape[0]):
        expected = z_torso + (world[i, 2] - wz)
        z = _window_median(depth, px[i, 0], px[i, 1], expected - DEPTH_TOLERANCE, expected + DEPTH_TOLERANCE, buf)
        measured[i] = z > 0.0
        if z <= 0.0:
            z = expected
        z += SURFACE_OFFSET
        out[i, 0] = -(px[i, 0] - cx) * z / fx
        out[i, 1] = -(px[i, 1] - cy) * z / fy
        out[i, 2] = z
    return True


@njit(cache=True)
def lift_prior(px, world, vis, intr, height, out):
    """Without depth: the metric landmarks scaled to the prior stature `height` (m) and translated so that
    their projection fits px best (weights = visibility). out (33, 3) metres in the Kinect frame. Returns
    False if the fit is degenerate (out untouched)."""
    fx, fy, cx, cy = intr[0], intr[1], intr[2], intr[3]
    tx = 0.5 * (world[L_SHOULDER, 0] + world[R_SHOULDER, 0] - world[L_HIP, 0] - world[R_HIP, 0])
    ty = 0.5 * (world[L_SHOULDER, 1] + world[R_SHOULDER, 1] - world[L_HIP, 1] - world[R_HIP, 1])
    tz = 0.5 * (world[L_SHOULDER, 2] + world[R_SHOULDER, 2] - world[L_HIP, 2] - world[R_HIP, 2])
    trunk = np.sqrt(tx * tx + ty * ty + tz * tz)
    if not trunk > 1e-3:
        return False
    scale = height * TRUNK_SHARE / trunk
    # Kinect-frame offsets from the root: a = scale * (-x, -y, z); unknown translation t. Per landmark:
    # fx t_x + du t_z = -(fx a_x + du a_z) and fy t_y + dv t_z = -(fy a_y + dv a_z), du = u - cx, dv = v - cy.
    # The normal equations have m01 = 0, so t_x and t_y follow from t_z in closed form.
    m00 = m11 = m02 = m12 = m22 = r0 = r1 = r2 = 0.0
    for i in range(px.shape[0]):
        wgt = vis[i]
        if wgt <= 0.0:
            continue
        ax, ay, az = -scale * world[i, 0], -scale * world[i, 1], scale * world[i, 2]
        du, dv = px[i, 0] - cx, px[i, 1] - cy
        b1, b2 = -(fx * ax + du * az), -(fy * ay + dv * az)
        m00 += wgt * fx * fx
        m11 += wgt * fy * fy
        m02 += wgt * fx * du
        m12 += wgt * fy * dv
        m22 += wgt * (du * du + dv * dv)
        r0 += wgt * fx * b1
        r1 += wgt * fy * b2
        r2 += wgt * (du * b1 + dv * b2)
    if not m00 > 0.0:
        return False
    den = m22 - m02 * m02 / m00 - m12 * m12 / m11
    if not abs(den) > 1e-9 * m22:
        return False
    t_z = (r2 - m02 * r0 / m00 - m12 * r1 / m11) / den
    t_x = (r0 - m02 * t_z) / m00
    t_y = (r1 - m12 * t_z) / m11
    if not t_z > 0.3:                  # the body must stand in front of the camera
        return False
    for i in range(px.shape[0]):
        out[i, 0] = -scale * world[i, 0] + t_x
        out[i, 1] = -scale * world[i, 1] + t_y
        out[i, 2] = scale * world[i, 2] + t_z
    return True


@njit(cache=True)
def to_kinect(landmarks, weights, out):
    """out (25, 3) = weights (25, 33) @ landmarks (33, 3), without BLAS."""
    for k in range(weights.shape[0]):
        for c in range(3):
            acc = 0.0
            for i in range(weights.shape[1]):
                if weights[k, i] != 0.0:
                    acc += weights[k, i] * landmarks[i, c]
            out[k, c] = acc
