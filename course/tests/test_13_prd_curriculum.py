"""Module 13: the projected ray distance and the curriculum.

Tests for course/scnerf/prd.py and course/scnerf/curriculum.py: the closest points of two
rays against the normal equations solved here with NumPy, invariant to the scale of the
directions and finite for parallel rays; the projected ray distance zero for exact
correspondences, equal to its definition (computed here from the camera's rays and
projections), growing with the camera's error, NaN exactly where a closest point lies
behind its camera, symmetric and differentiable; the curriculum's groups at every stage
and at the exact start steps, for partial curricula too; and the bad inputs. The camera
is module 12's (the reference where it is present).
"""

import copy

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from course.grader import GradingFailure, earlier_module, exercise, expect_value_error
from data_synthetic.scenes import case_rng

from .common import describe, to_numpy

prd = exercise("scnerf.prd")
curriculum = exercise("scnerf.curriculum")
camera_module = earlier_module("scnerf.camera")
points = pytest.mark.points


# --- closest_points_between_rays ------------------------------------------------------------


def closest_np(o_a, d_a, o_b, d_b):
    """t_a, t_b of the closest points, from the normal equations of
    min |o_a + t_a d_a - o_b - t_b d_b|^2: [[a, -b], [b, -c]] (t_a, t_b) = (-d, -e)."""
    w = o_a - o_b
    dot = lambda x, y: np.sum(x * y, axis=-1)  # noqa: E731
    A = np.stack(
        [
            np.stack([dot(d_a, d_a), -dot(d_a, d_b)], -1),
            np.stack([dot(d_a, d_b), -dot(d_b, d_b)], -1),
        ],
        axis=-2,
    )
    t = np.linalg.solve(A, -np.stack([dot(d_a, w), dot(d_b, w)], -1)[..., None])[..., 0]
    return t[:, 0], t[:, 1]


def call_closest(o_a, d_a, o_b, d_b, dtype=torch.float64):
    args = [torch.as_tensor(v, dtype=dtype) for v in (o_a, d_a, o_b, d_b)]
    out = prd.closest_points_between_rays(*args)
    if not isinstance(out, tuple | list) or len(out) != 4:
        raise GradingFailure(
            "closest_points_between_rays should return a tuple (x_a, x_b, t_a, t_b)"
        )
    N = len(o_a)
    x_a, x_b = (to_numpy(v, name, (N, 3)) for v, name in zip(out[:2], ("x_a", "x_b"), strict=True))
    t_a, t_b = (to_numpy(v, name, (N,)) for v, name in zip(out[2:], ("t_a", "t_b"), strict=True))
    return x_a, x_b, t_a, t_b


def skew_rays(seed: int, N: int = 20):
    """N pairs of random rays at least ~18 degrees from parallel, directions not unit."""
    rng = case_rng(seed)
    o_a, o_b = rng.uniform(-2.0, 2.0, (2, N, 3))
    d_a = rng.normal(size=(N, 3))
    d_b = rng.normal(size=(N, 3))
    sin2 = np.sum(np.cross(d_a, d_b) ** 2, -1) / np.sum(d_a**2, -1) / np.sum(d_b**2, -1)
    d_b[sin2 < 0.1] = np.cross(d_a, d_b)[sin2 < 0.1]  # perpendicular instead
    d_a *= rng.uniform(0.3, 3.0, (N, 1))
    d_b *= rng.uniform(0.3, 3.0, (N, 1))
    return o_a, d_a, o_b, d_b


def relative_error(got: np.ndarray, expected: np.ndarray) -> float:
    return float(np.max(np.abs(got - expected) / (1.0 + np.abs(expected))))


# float32 arithmetic on these rays is accurate to ~1e-6 relative.
CLOSEST_RTOL = 1e-5


@points(3)
def test_closest_points_match_the_normal_equations():
    for dtype in (torch.float64, torch.float32):
        o_a, d_a, o_b, d_b = skew_rays(200)
        x_a, x_b, t_a, t_b = call_closest(o_a, d_a, o_b, d_b, dtype)
        e_a, e_b = closest_np(o_a, d_a, o_b, d_b)
        error = max(relative_error(t_a, e_a), relative_error(t_b, e_b))
        if error > CLOSEST_RTOL:
            hint = ""
            if max(relative_error(t_a, e_b), relative_error(t_b, e_a)) < CLOSEST_RTOL:
                hint = ": t_a and t_b are swapped"
            elif max(relative_error(t_a, -e_a), relative_error(t_b, -e_b)) < CLOSEST_RTOL:
                hint = ": t_a and t_b have the wrong sign (w = o_a - o_b)"
            raise GradingFailure(
                f"{str(dtype)[6:]} rays: t_a, t_b differ from the solution of the normal "
                f"equations by up to {error:.3g} (relative){hint}"
            )
        for x, o, d, t, side in ((x_a, o_a, d_a, e_a, "a"), (x_b, o_b, d_b, e_b, "b")):
            if relative_error(x, o + t[:, None] * d) > CLOSEST_RTOL:
                raise GradingFailure(
                    f"{str(dtype)[6:]} rays: x_{side} is not o_{side} + t_{side} d_{side}"
                )


@points(2)
def test_closest_points_do_not_depend_on_the_length_of_the_directions():
    o_a, d_a, o_b, d_b = skew_rays(201)
    rng = case_rng(202)
    s_a = rng.choice([-1.0, 1.0], (len(o_a), 1)) * rng.uniform(0.2, 5.0, (len(o_a), 1))
    s_b = rng.choice([-1.0, 1.0], (len(o_a), 1)) * rng.uniform(0.2, 5.0, (len(o_a), 1))
    x_a, x_b, t_a, t_b = call_closest(o_a, d_a, o_b, d_b)
    y_a, y_b, u_a, u_b = call_closest(o_a, s_a * d_a, o_b, s_b * d_b)
    if max(relative_error(y_a, x_a), relative_error(y_b, x_b)) > 1e-8:
        raise GradingFailure(
            "scaling d_a and d_b (by factors of -5 to 5) moved the closest points; they are "
            "points of the lines, whatever the length or sign of their directions"
        )
    if max(relative_error(u_a * s_a[:, 0], t_a), relative_error(u_b * s_b[:, 0], t_b)) > 1e-8:
        raise GradingFailure(
            "with d_a scaled by s, t_a should be divided by s (the same point o_a + t_a d_a)"
        )


@points(2)
def test_closest_points_of_parallel_rays_are_finite():
    rng = case_rng(203)
    o_a, d_a, o_b, d_b = skew_rays(204, N=8)
    d_b[0] = 2.0 * d_a[0]  # exactly parallel
    d_b[1] = -0.5 * d_a[1]  # exactly anti-parallel
    d_b[2] = d_a[2]
    o_b[2] = o_a[2] + 3.0 * d_a[2]  # the same line
    perpendicular = np.cross(d_a[3], rng.normal(size=3))
    d_b[3] = d_a[3] + 1e-9 * perpendicular  # parallel to 1e-9
    for dtype in (torch.float64, torch.float32):
        x_a, x_b, t_a, t_b = call_closest(o_a, d_a, o_b, d_b, dtype)
        finite = np.all(np.isfinite(np.concatenate([x_a, x_b], 1)), axis=1)
        finite &= np.isfinite(t_a) & np.isfinite(t_b)
        if not finite.all():
            (bad,) = np.nonzero(~finite)
            kinds = ["parallel", "anti-parallel", "the same line", "parallel to 1e-9"]
            raise GradingFailure(
                f"{str(dtype)[6:]} rays: pair(s) {bad.tolist()} (of which "
                f"{[kinds[i] for i in bad if i < 4]}) gave NaN or inf: D = a c - b^2 "
                "vanishes for parallel rays; clamp it so that they get finite points"
            )
        e_a, e_b = closest_np(o_a[4:], d_a[4:], o_b[4:], d_b[4:])
        if max(relative_error(t_a[4:], e_a), relative_error(t_b[4:], e_b)) > CLOSEST_RTOL:
            raise GradingFailure(
                "rays that are not parallel, in a batch with parallel ones, got other t than "
                "the normal equations give: only near-parallel pairs may be treated apart"
            )


@points(1)
def test_closest_points_bad_input():
    o_a, d_a, o_b, d_b = (torch.as_tensor(v) for v in skew_rays(205, N=4))
    f = prd.closest_points_between_rays
    expect_value_error(f, o_a[:, :2], d_a, o_b, d_b, case="o_a of shape (4, 2)")
    expect_value_error(f, o_a, d_a, o_b[:3], d_b[:3], case="4 rays a and 3 rays b")
    zero = d_b.clone()
    zero[1] = 0.0
    expect_value_error(f, o_a, d_a, o_b, zero, case="a zero direction in d_b")
    nan = o_a.clone()
    nan[0, 0] = float("nan")
    expect_value_error(f, nan, d_a, o_b, d_b, case="a NaN in o_a")


# --- projected_ray_distance ---------------------------------------------------------------


def look_at(eye: np.ndarray) -> np.ndarray:
    """c2w of an OpenGL camera at ``eye`` looking at the origin, z up."""
    back = eye / np.linalg.norm(eye)
    right = np.cross([0.0, 0.0, 1.0], back)
    right /= np.linalg.norm(right)
    c2w = np.eye(4)
    c2w[:3, :3] = np.stack([right, np.cross(back, right), back], axis=1)
    c2w[:3, 3] = eye
    return c2w


def float64_camera(H, W, K, c2w, distortion=(0.0, 0.0)):
    """Module 12's camera in float64, its initial values set from the float64 case (the
    constructor stores float32) so that exact correspondences meet to ~1e-12."""
    cam = camera_module.SelfCalibratingCamera(H, W, K, c2w, distortion, 3).double()
    with torch.no_grad():
        cam.K0.copy_(torch.as_tensor(K))
        cam.R0.copy_(torch.as_tensor(c2w[:, :3, :3]))
        cam.t0.copy_(torch.as_tensor(c2w[:, :3, 3]))
        cam.k0.copy_(torch.as_tensor(distortion, dtype=torch.float64))
    return cam


def two_view_case(seed: int, N: int = 30):
    """A float64 camera seeing a ball of points from two views 30 to 50 degrees apart,
    and the exact correspondences (p_a in image 0, p_b in image 1) of N points."""
    rng = case_rng(seed)
    H, W = 24, 32
    f = W * rng.uniform(0.9, 1.2)
    K = np.array(
        [
            [f * rng.uniform(0.95, 1.05), 0.0, W / 2],
            [0.0, f * rng.uniform(0.95, 1.05), H / 2],
            [0, 0, 1],
        ]
    )
    K[:2, 2] += rng.uniform(-1.0, 1.0, 2)
    azimuth = rng.uniform(0.0, 2 * np.pi)
    elevations = rng.uniform(-0.4, 0.4, 2)
    azimuths = [azimuth, azimuth + rng.choice([-1, 1]) * rng.uniform(0.5, 0.9)]
    eyes = [
        rng.uniform(3.5, 4.5) * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
        for a, e in zip(azimuths, elevations, strict=True)
    ]
    c2w = np.stack([look_at(eye) for eye in eyes])
    k = (rng.uniform(0.05, 0.12), rng.uniform(-0.02, 0.02))
    cam = float64_camera(H, W, K, c2w, k)
    X = rng.normal(size=(N, 3))
    X *= rng.uniform(0.0, 0.8, (N, 1)) / np.linalg.norm(X, axis=1, keepdims=True)
    X = torch.as_tensor(X)
    with torch.no_grad():
        p_a, p_b = cam.project(X, 0), cam.project(X, 1)
    return cam, p_a, p_b, rng


def distance(cam, idx_a, idx_b, p_a, p_b) -> np.ndarray:
    return to_numpy(
        prd.projected_ray_distance(cam, idx_a, idx_b, p_a, p_b),
        "projected_ray_distance",
        (len(p_a),),
    )


def definition(cam, idx_a, idx_b, p_a, p_b) -> dict:
    """The terms of the distance, from the camera's rays and projections and the closest
    points computed here: d_A = |pi_A(x_B) - p_A|, d_B = |pi_B(x_A) - p_B|, and the
    projections of each closest point into its own image (the mistake)."""
    with torch.no_grad():
        (o_a, d_a), (o_b, d_b) = cam(idx_a, p_a), cam(idx_b, p_b)
        o_a, d_a, o_b, d_b = (v.numpy() for v in (o_a, d_a, o_b, d_b))
        t_a, t_b = closest_np(o_a, d_a, o_b, d_b)
        x_a = torch.as_tensor(o_a + t_a[:, None] * d_a)
        x_b = torch.as_tensor(o_b + t_b[:, None] * d_b)
        norm = lambda p, q: torch.linalg.vector_norm(p - q, dim=-1).numpy()  # noqa: E731
        return {
            "d_A": norm(cam.project(x_b, idx_a), p_a),
            "d_B": norm(cam.project(x_a, idx_b), p_b),
            "own": 0.5 * (norm(cam.project(x_a, idx_a), p_a) + norm(cam.project(x_b, idx_b), p_b)),
            "t_a": t_a,
            "t_b": t_b,
        }


def perturb(cam, focal=0.0, rotation=0.0, k1=0.0, direction=None):
    """A copy of ``cam`` with its focal lengths scaled by 1 + focal, image 1's rotation
    residual ``rotation`` times ``direction`` and k1 moved by ``k1``."""
    wrong = copy.deepcopy(cam)
    with torch.no_grad():
        wrong.intrinsics_residual[:2] = focal * torch.diagonal(wrong.K0)[:2]
        if direction is not None:
            wrong.rotation_residual[1] = rotation * torch.as_tensor(direction)
        wrong.distortion_residual[0] = k1
    return wrong


def rotation_direction(rng) -> np.ndarray:
    """A unit 6D residual that turns the identity's a1 and a2 off their axes."""
    direction = rng.normal(size=6) * [0, 1, 1, 1, 0, 1]
    return direction / np.linalg.norm(direction)


@points(2)
def test_prd_is_zero_for_exact_correspondences():
    cam, p_a, p_b, _ = two_view_case(210)
    d = distance(cam, 0, 1, p_a, p_b)
    if not np.all(np.isfinite(d)) or np.max(d) > 1e-6:
        raise GradingFailure(
            "exact correspondences under the true camera (float64): the projected ray "
            f"distance is {describe(d)} px, expected 0 (the two rays meet at the point)"
        )


@points(3)
def test_prd_matches_its_definition():
    cam, p_a, p_b, rng = two_view_case(211)
    wrong = perturb(cam, focal=0.04, rotation=0.03, k1=0.03, direction=rotation_direction(rng))
    got = distance(wrong, 0, 1, p_a, p_b)
    terms = definition(wrong, 0, 1, p_a, p_b)
    expected = 0.5 * (terms["d_A"] + terms["d_B"])
    if not np.all(np.isfinite(got)) or relative_error(got, expected) > 1e-6:
        close = lambda x: np.all(np.isfinite(got)) and relative_error(got, x) < 1e-6  # noqa: E731
        hint = ""
        if close(terms["d_A"]) or close(terms["d_B"]):
            hint = (
                ": it holds only one image's term; average |pi_A(x_B) - p_A| and |pi_B(x_A) - p_B|"
            )
        elif close(terms["own"]):
            hint = (
                ": each closest point is projected into its own image (pi_A(x_A), always "
                "~0); project x_B into image A and x_A into image B"
            )
        raise GradingFailure(
            "with the focal lengths 4% off, k1 off by 0.03 and image 1's rotation off, the "
            f"distance is {describe(got)} px, expected (|pi_A(x_B) - p_A| + "
            f"|pi_B(x_A) - p_B|) / 2 = {describe(expected)} px{hint}"
        )


@points(3)
def test_prd_grows_with_the_camera_error():
    # Each error doubles along the row: the distance about doubles too (the reference's
    # smallest mean over hidden cases is ~1e-4 px, float64 noise ~1e-10 px).
    cam, p_a, p_b, rng = two_view_case(212)
    direction = rotation_direction(rng)
    kinds = {
        "the focal lengths": ((0.01, 0.02, 0.04, 0.08), lambda e: perturb(cam, focal=e)),
        "image 1's rotation": (
            (0.005, 0.01, 0.02, 0.04),
            lambda e: perturb(cam, rotation=e, direction=direction),
        ),
        "k1": ((0.02, 0.04, 0.08, 0.16), lambda e: perturb(cam, k1=e)),
    }
    for kind, (errors, wrong) in kinds.items():
        means = [float(np.mean(distance(wrong(e), 0, 1, p_a, p_b))) for e in errors]
        if not (means[0] > 1e-6 and np.all(np.diff(means) > 0)):
            raise GradingFailure(
                f"with {kind} off by {list(errors)}, the mean distance is "
                f"{[float(f'{m:.3g}') for m in means]} px: it should be positive and grow "
                "with the error"
            )


def behind_case(seed: int):
    """A float64 camera of two images and correspondences (p_a in image 0, p_b in image 1)
    whose closest points are: pairs 0-9 exact, in front of both cameras; pair 10, x_A
    behind camera A (t_a < 0) while t_b > 0, with x_B in front of A and x_A in front of B
    (so both projections exist); pair 11, the rays meeting behind both cameras.

    Built in the frame of camera A (at 0, looking down -z): ray A of direction
    d_a = (m, 0, -1) has x_A = t_a d_a; x_B = x_A + mu (1, 0, m) (perpendicular to d_a) lies
    in front of A; camera B looks along +y from x_B - t_b (0, 1, 0). A random rigid motion
    then moves the two cameras."""
    rng = case_rng(seed)
    H, W = 24, 32
    f = W * rng.uniform(0.6, 0.9)
    K = np.array([[f, 0.0, W / 2], [0.0, f * rng.uniform(0.95, 1.05), H / 2], [0.0, 0.0, 1.0]])
    m = rng.uniform(0.5, 0.9)
    t_a, t_b = -rng.uniform(0.5, 1.5), rng.uniform(1.0, 3.0)
    x_a = t_a * np.array([m, 0.0, -1.0])
    mu = t_a / m - rng.uniform(0.5, 1.5)  # x_B.z = -t_a + mu m < 0: in front of camera A
    x_b = x_a + mu * np.array([1.0, 0.0, m])
    B = np.eye(4)
    B[:3, :3] = [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]  # -z_cam = +y_world
    B[:3, 3] = x_b - t_b * np.array([0.0, 1.0, 0.0])
    motion = np.eye(4)
    motion[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    motion[:3, 3] = rng.uniform(-2.0, 2.0, 3)
    c2w = np.stack([motion, motion @ B])
    cam = float64_camera(H, W, K, c2w)
    # Pairs 0-9: points in front of both cameras (depth > 1 in A, in front of B).
    X = np.stack(
        [
            rng.uniform(-1.0, 1.0, 10),
            B[1, 3] + rng.uniform(1.5, 3.0, 10),
            -rng.uniform(1.5, 3.0, 10),
        ],
        axis=1,
    )
    # Pair 11: the point Y behind both cameras; the pixels of 2 C - Y see it backwards.
    Y = np.array([0.0, B[1, 3] - 1.0, 1.0])
    to_world = lambda p: p @ motion[:3, :3].T + motion[:3, 3]  # noqa: E731
    with torch.no_grad():
        pixel = lambda points, i: cam.project(torch.as_tensor(to_world(points)), i)  # noqa: E731
        # -x_A lies in front of A on ray A; x_B lies in front of B on ray B.
        p_a = torch.cat([pixel(X, 0), pixel(-x_a[None], 0), pixel(-Y[None], 0)])
        p_b = torch.cat(
            [pixel(X, 1), pixel(x_b[None], 1), pixel(2.0 * B[None, :3, 3] - Y[None], 1)]
        )
    return cam, p_a, p_b


@points(3)
def test_prd_is_nan_where_the_rays_meet_behind_a_camera():
    cam, p_a, p_b = behind_case(213)
    terms = definition(cam, 0, 1, p_a, p_b)
    with torch.no_grad():
        (o_a, d_a), (o_b, d_b) = cam(0, p_a), cam(1, p_b)
    _, _, t_a, t_b = call_closest(o_a, d_a, o_b, d_b)
    if max(relative_error(t_a, terms["t_a"]), relative_error(t_b, terms["t_b"])) > 1e-6:
        raise GradingFailure(
            "closest_points_between_rays gives other t than the normal equations on these "
            "rays; fix it first (its tests say how)"
        )
    for swap in (False, True):
        if swap:  # image 1 as A: now t_b is the negative one
            got = distance(cam, 1, 0, p_b, p_a)
            ts = np.stack([terms["t_b"], terms["t_a"]], 1)
        else:
            got = distance(cam, 0, 1, p_a, p_b)
            ts = np.stack([terms["t_a"], terms["t_b"]], 1)
        defined = np.all(ts > 0, axis=1)
        for k in np.nonzero(defined != np.isfinite(got))[0]:
            t_text = f"t_a = {ts[k, 0]:.2f}, t_b = {ts[k, 1]:.2f}"
            if defined[k]:
                raise GradingFailure(
                    f"pair {k}: both closest points lie in front ({t_text}) yet the distance is NaN"
                )
            raise GradingFailure(
                f"pair {k}: a closest point lies behind its camera ({t_text}) yet the "
                f"distance is {got[k]:.3g} px: it is defined only where t_a > 0 and t_b > 0 "
                "(return NaN elsewhere)"
            )


@points(2)
def test_prd_is_symmetric():
    cam, p_a, p_b, rng = two_view_case(214)
    wrong = perturb(cam, focal=0.03, rotation=0.02, k1=0.02, direction=rotation_direction(rng))
    forward = distance(wrong, 0, 1, p_a, p_b)
    backward = distance(wrong, 1, 0, p_b, p_a)
    if relative_error(backward, forward) > 1e-9:
        raise GradingFailure(
            "swapping images A and B (and p_a with p_b) changed the distance from "
            f"{describe(forward)} to {describe(backward)} px: it should treat both alike"
        )
    # An index per pair: half of the pairs with the images the other way round.
    swap = torch.as_tensor(rng.random(len(p_a)) < 0.5)
    idx_a, idx_b = swap.long(), 1 - swap.long()
    q_a = torch.where(swap[:, None], p_b, p_a)
    q_b = torch.where(swap[:, None], p_a, p_b)
    mixed = distance(wrong, idx_a, idx_b, q_a, q_b)
    if relative_error(mixed, forward) > 1e-9:
        raise GradingFailure(
            "with a tensor of image indices per pair, half of them swapped, the distance "
            "changed: use idx_a and idx_b pair by pair"
        )


@points(2)
def test_prd_is_differentiable():
    # fx alone 5% off: the rays miss each other across the epipolar lines, so the mean
    # distance is smooth there (a change of both focals moves the pixels mostly along
    # them, where many distances are near 0 and the mean has kinks).
    cam, p_a, p_b, _ = two_view_case(215)
    wrong = perturb(cam)
    with torch.no_grad():
        wrong.intrinsics_residual[0] = 0.05 * wrong.K0[0, 0]
    d = prd.projected_ray_distance(wrong, 0, 1, p_a, p_b)
    if not isinstance(d, torch.Tensor) or not d.requires_grad:
        raise GradingFailure(
            "the distance is not in the autograd graph of the camera's parameters: compute "
            "it with torch operations (no .detach(), .numpy() or torch.tensor(...))"
        )
    loss = d[torch.isfinite(d)].mean()
    loss.backward()
    g = wrong.intrinsics_residual.grad
    if g is None or not bool(torch.any(g[:2] != 0)):
        raise GradingFailure("no gradient of the distance reaches the focal lengths")
    # A gradient step on the focal lengths alone, to lower the distance by a tenth to
    # first order, lowers it (the reference: by 10% on every hidden case).
    step = 0.1 * float(loss.detach()) / float((g[:2] ** 2).sum())
    with torch.no_grad():
        wrong.intrinsics_residual[:2] -= step * g[:2]
        after = prd.projected_ray_distance(wrong, 0, 1, p_a, p_b)
    after = float(after[torch.isfinite(after)].mean())
    if not after < float(loss.detach()):
        raise GradingFailure(
            f"a gradient step on the focal lengths took the mean distance from "
            f"{float(loss.detach()):.4g} to {after:.4g} px: its gradient points the wrong way"
        )


@points(1)
def test_prd_bad_input():
    cam, p_a, p_b, _ = two_view_case(216, N=4)
    f = prd.projected_ray_distance
    expect_value_error(f, cam, 0, 1, p_a[:, :1], p_b, case="p_a of shape (4, 1)")
    expect_value_error(f, cam, 0, 1, p_a, p_b[:3], case="4 pixels p_a and 3 pixels p_b")
    expect_value_error(f, cam, 0, 2, p_a, p_b, case="idx_b = 2 for a camera of 2 images")


# --- Curriculum ---------------------------------------------------------------------------

# What each stage adds (the module's docstring: NeRF first, then intrinsics and extrinsics, then
# distortion and ray offsets, then the PRD loss), written out here.
ADDS = {
    "nerf": {"nerf"},
    "camera": {"intrinsics", "extrinsics"},
    "distortion": {"distortion", "ray_offsets"},
    "prd": {"prd"},
}


def expected_groups(starts: dict, step: int) -> set:
    return set().union(*(ADDS[s] for s, start in starts.items() if start <= step))


def groups_at(plan, step: int) -> set:
    got = plan.groups(step)
    if not isinstance(got, set | frozenset):
        raise GradingFailure(
            f"Curriculum.groups({step}) should return a set of group names, got "
            f"{type(got).__name__}"
        )
    return set(got)


def check_groups(starts: dict, steps) -> None:
    plan = curriculum.Curriculum(starts)
    for step in steps:
        got, expected = groups_at(plan, step), expected_groups(starts, step)
        if got == expected:
            continue
        latest = max((s for s in starts if starts[s] <= step), key=list(ADDS).index)
        starting = [s for s, start in starts.items() if start == step]
        hint = ""
        if got == ADDS[latest]:
            hint = (
                f": only the latest stage's groups train; earlier stages stay on (from "
                f"{latest!r} on, every group of the stages before it trains too)"
            )
        elif starting and got == expected_groups(starts, step - 1):
            hint = (
                f": step {step} is the first step of {starting}, whose groups do not train "
                "yet; a stage trains from its start step on (start <= step)"
            )
        raise GradingFailure(
            f"Curriculum({starts}).groups({step}) is {sorted(got)}, expected "
            f"{sorted(expected)}{hint}"
        )


def random_starts(seed: int) -> dict:
    rng = case_rng(seed)
    camera, distortion, loss = np.cumsum(rng.integers(1, 400, 3))
    return {"nerf": 0, "camera": int(camera), "distortion": int(distortion), "prd": int(loss)}


def around(starts: dict) -> list[int]:
    """Every start step, the steps just before and after, and one far later."""
    steps = {0, 1, max(starts.values()) + 10**6}
    for start in starts.values():
        steps |= {max(start - 1, 0), start, start + 1}
    return sorted(steps)


@points(3)
def test_curriculum_groups_at_every_stage():
    starts = random_starts(220)
    check_groups(starts, around(starts))
    plan = curriculum.Curriculum(starts)
    for group in ("intrinsics", "prd"):
        stage = "camera" if group == "intrinsics" else "prd"
        if plan.trains(group, starts[stage] - 1) or not plan.trains(group, starts[stage]):
            raise GradingFailure(
                f"trains({group!r}, step) should be False before step {starts[stage]} and "
                "True from it on"
            )


@points(1)
def test_curriculum_stage():
    starts = random_starts(221)
    plan = curriculum.Curriculum(starts)
    order = list(ADDS)
    for step in around(starts)[::-1]:  # later steps first: step 0 is where a bug crashes
        expected = max((s for s in starts if starts[s] <= step), key=order.index)
        got = plan.stage(step)
        if got != expected:
            starting = [s for s, start in starts.items() if start == step]
            hint = ""
            if starting and got == order[order.index(expected) - 1]:
                hint = "; a stage trains from its start step on (start <= step)"
            raise GradingFailure(
                f"Curriculum({starts}).stage({step}) is {got!r}, expected {expected!r}{hint}"
            )


@points(2)
def test_partial_curricula():
    rng = case_rng(222)
    a, b = (int(v) for v in np.cumsum(rng.integers(1, 300, 2)))
    for starts in (
        {"nerf": 0},  # NeRF on a frozen camera
        {"nerf": 0, "camera": a, "prd": b},  # no distortion stage
        {"nerf": 0, "camera": a, "distortion": b},  # no PRD
        {"nerf": 0, "camera": 0, "distortion": a},  # two stages at step 0
        {"nerf": 0, "camera": a, "distortion": a, "prd": a},  # three at once
    ):
        check_groups(starts, around(starts))


@points(1)
def test_curriculum_evenly():
    total = int(case_rng(223).integers(100, 10_000))
    plan = curriculum.Curriculum.evenly(total)
    starts = {s: k * total // 4 for k, s in enumerate(ADDS)}
    check_groups(starts, around(starts))
    for step in around(starts):
        if groups_at(plan, step) != expected_groups(starts, step):
            raise GradingFailure(
                f"Curriculum.evenly({total}).groups({step}) is {sorted(groups_at(plan, step))}"
                f", expected {sorted(expected_groups(starts, step))}"
            )
    two = curriculum.Curriculum.evenly(total, ("nerf", "camera"))
    half = total // 2
    if groups_at(two, half - 1) != {"nerf"} or groups_at(two, half) != {
        "nerf",
        "intrinsics",
        "extrinsics",
    }:
        raise GradingFailure(
            f"Curriculum.evenly({total}, ('nerf', 'camera')) should train the camera from step "
            f"{half} on, and never the distortion or the PRD"
        )


@points(1)
def test_curriculum_bad_input():
    plan = curriculum.Curriculum({"nerf": 0, "camera": 10})
    expect_value_error(plan.groups, -1, case="step = -1")
    expect_value_error(plan.groups, 2.5, case="step = 2.5")
    expect_value_error(plan.groups, True, case="step = True")
    expect_value_error(plan.stage, -3, case="step = -3")
