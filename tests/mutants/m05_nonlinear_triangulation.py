"""Mistakes in module 5, nonlinear triangulation (solutions/sfm/nonlinear_triangulation.py)."""

from . import Mutant

FILE = "sfm/nonlinear_triangulation.py"
FUNCTION = "nonlinear_triangulation"
JACOBIAN = (
    "            J = (M[None, :2, :] - uv[:, :, None] * M[None, 2:, :]) / p[:, 2, None, None]\n"
)
WRONG_JACOBIAN = (
    "            J = (uv[:, :, None] * M[None, 2:, :] - M[None, :2, :]) / p[:, 2, None, None]\n"
)
ACCEPT = "        better = np.isfinite(cost_new) & (cost_new < cost[index])\n"
RESIDUALS = (
    "        r = np.hstack([uv1 - x1[index], uv2 - x2[index]])  # (N, 4): both views count\n"
)
JACOBIANS = "        J = np.concatenate([J1, J2], axis=1)  # (N, 4, 3)\n"

MUTANTS = [
    Mutant(
        id="nt-jacobian-sign",
        module=5,
        file=FILE,
        function=FUNCTION,
        find=JACOBIAN,
        replace=WRONG_JACOBIAN,
        phrase="with a sign error in J or r every step goes uphill",
        mistake="the Jacobian of the projection with the wrong sign (LM rejects every step)",
    ),
    Mutant(
        id="nt-gauss-newton-jacobian-sign",
        module=5,
        file=FILE,
        function=FUNCTION,
        find=JACOBIAN,
        replace=WRONG_JACOBIAN,
        also=((ACCEPT, "        better = np.isfinite(cost_new)\n"),),
        phrase="moves the points uphill",
        mistake="plain Gauss-Newton (every step taken) with the Jacobian of the wrong sign",
    ),
    Mutant(
        id="nt-view-1-only",
        module=5,
        file=FILE,
        function=FUNCTION,
        find=RESIDUALS,
        replace="        r = uv1 - x1[index]\n",
        also=((JACOBIANS, "        J = J1\n"),),
        phrase="view 1 is fitted exactly but view 2 is not",
        mistake="the reprojection error of view 1 only",
    ),
    Mutant(
        id="nt-view-2-only",
        module=5,
        file=FILE,
        function=FUNCTION,
        find=RESIDUALS,
        replace="        r = uv2 - x2[index]\n",
        also=((JACOBIANS, "        J = J2\n"),),
        phrase="view 2 is fitted exactly but view 1 is not",
        mistake="the reprojection error of view 2 only",
    ),
    Mutant(
        id="nt-fixed-iterations",
        module=5,
        file=FILE,
        function=FUNCTION,
        find="    for _ in range(max_iters):\n",
        replace="    for _ in range(2):\n",
        phrase="a second call, started from the X it returned",
        mistake="a fixed 2 iterations instead of iterating to convergence",
    ),
    Mutant(
        id="nt-batch-damping",
        module=5,
        file=FILE,
        function=FUNCTION,
        find=ACCEPT,
        replace=(
            "        better = np.full(len(index), bool(np.all(np.isfinite(cost_new)) "
            "and cost_new.sum() < cost[index].sum()))\n"
        ),
        phrase="point by point",
        mistake="one Levenberg-Marquardt decision for the whole batch (accept and damp all "
        "points together, by the total error)",
    ),
    Mutant(
        id="nt-every-step-taken",
        module=5,
        file=FILE,
        function=FUNCTION,
        find=ACCEPT,
        replace="        better = np.isfinite(cost_new)\n",
        phrase="accept a step only for the points whose error it lowers",
        mistake="plain Gauss-Newton: every step taken, even one that raises a point's error",
    ),
    Mutant(
        id="nt-rejects-starts-behind",
        module=5,
        file=FILE,
        function=FUNCTION,
        find="    K = K / K[2, 2]\n",
        replace=(
            "    K = K / K[2, 2]\n"
            "    for C, R in ((C1, R1), (C2, R2)):\n"
            "        if np.any((X0 - C) @ R[2] <= 0):\n"
            '            raise ValueError("X0 has points behind a camera")\n'
        ),
        phrase="leave the cheirality test to the caller",
        mistake="raising ValueError for a start behind a camera",
    ),
    Mutant(
        id="nt-X0-unchecked",
        module=5,
        file=FILE,
        function=FUNCTION,
        find='    X0 = check_array(X0, "X0", (None, 3), min_rows=1)\n',
        replace="    X0 = np.asarray(X0, dtype=float)\n",
        phrase="with a NaN in X0 returned normally",
        mistake="no check of X0 (a NaN start is returned as NaN)",
    ),
]
