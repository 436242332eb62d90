"""The reference agrees with OpenCV wherever both implement the same algorithm.

Tolerances are rounding-level: these are the same linear systems and the same optimum,
so anything larger than a few ulps of the problem's scale is a difference of method. The
one exception is the pose along the flattest direction of the PnP minimum, which each
solver leaves where it stops: there the two must reach the same cost.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from course.provided.geometry import project, projection_matrix, rotation_angle_deg
from data_synthetic.scenes import two_view_problem
from solutions.sfm.fundamental import estimate_fundamental_matrix, sampson_distance
from solutions.sfm.pnp import linear_pnp, nonlinear_pnp
from solutions.sfm.triangulation import linear_triangulation


@pytest.fixture(params=[0, 1, 2])
def problem(request):
    return two_view_problem(200, noise_px=1.0, seed=request.param)


def test_eight_point_matches_findFundamentalMat(problem):
    F = estimate_fundamental_matrix(problem.x1, problem.x2)
    F_cv, _ = cv2.findFundamentalMat(problem.x1, problem.x2, cv2.FM_8POINT)
    F_cv /= np.linalg.norm(F_cv)
    assert min(np.abs(F - F_cv).max(), np.abs(F + F_cv).max()) < 1e-8


def test_sampson_distance_is_the_root_of_opencvs(problem):
    F = estimate_fundamental_matrix(problem.x1, problem.x2)
    h1 = np.hstack([problem.x1, np.ones((len(problem.x1), 1))])
    h2 = np.hstack([problem.x2, np.ones((len(problem.x2), 1))])
    # cv2.sampsonDistance takes one pair at a time and returns the squared distance.
    pairs = zip(h1, h2, strict=True)
    squared = np.array([cv2.sampsonDistance(a[:, None], b[:, None], F) for a, b in pairs])
    ours = sampson_distance(F, problem.x1, problem.x2)
    np.testing.assert_allclose(ours**2, squared, rtol=1e-9)


def test_linear_triangulation_matches_triangulatePoints(problem):
    p = problem
    X = linear_triangulation(p.K1, p.C1, p.R1, p.C2, p.R2, p.x1, p.x2)
    P1, P2 = projection_matrix(p.K1, p.C1, p.R1), projection_matrix(p.K2, p.C2, p.R2)
    X_h = cv2.triangulatePoints(P1, P2, p.x1.T, p.x2.T)
    np.testing.assert_allclose(X, (X_h[:3] / X_h[3]).T, atol=1e-9 * np.abs(p.X).max())


def test_nonlinear_pnp_reaches_opencvs_optimum(problem):
    p = problem
    C, R = nonlinear_pnp(p.X, p.x2, p.K2, *linear_pnp(p.X, p.x2, p.K2))
    ok, rvec, tvec = cv2.solvePnP(p.X, p.x2, p.K2, None, flags=cv2.SOLVEPNP_ITERATIVE)
    assert ok
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 200, 1e-15)
    rvec, tvec = cv2.solvePnPRefineLM(p.X, p.x2, p.K2, None, rvec, tvec, criteria=criteria)
    R_cv = cv2.Rodrigues(rvec)[0]
    C_cv = -R_cv.T @ tvec.ravel()
    # The same optimum: our cost is OpenCV's, or lower, to rounding.
    cost = np.sum((project(p.K2, C, R, p.X) - p.x2) ** 2)
    cost_cv = np.sum((project(p.K2, C_cv, R_cv, p.X) - p.x2) ** 2)
    assert cost <= cost_cv * (1 + 1e-10), (cost, cost_cv)
    # The pose along the minimum's flattest direction (a rotation traded against a shift
    # of the centre) is set only to where the two solvers stop; 1 px of noise on 200
    # points leaves the pose uncertain by about sigma / (f sqrt N) ~ 0.004 deg, and the
    # two must agree to a small fraction of that (measured with OpenCV 5.1: 0 to 1.7e-6
    # deg on these three problems).
    assert rotation_angle_deg(R, R_cv) < 1e-4
    np.testing.assert_allclose(C, C_cv, atol=1e-6 * np.abs(p.C2).max())
