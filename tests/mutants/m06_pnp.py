"""Mistakes in module 6, PnP: linear, RANSAC, nonlinear (solutions/sfm/pnp.py)."""

from . import Mutant

FILE = "sfm/pnp.py"
RETURN_POSE = "    C = -R.T @ t\n    return C, R\n"
ERRORS = "        errors = np.linalg.norm(project(K, C, R, X) - x, axis=1)\n"

MUTANTS = [
    Mutant(
        id="pnp-not-orthonormal",
        module=6,
        file=FILE,
        function="linear_pnp",
        find="    R = U @ Vt\n",
        replace="    R = P[:, :3] / S.mean()\n",
        phrase="re-orthogonalise the 3x3 part of P by SVD",
        mistake="R = M / lambda, the DLT's 3x3 part not projected onto the rotations",
    ),
    Mutant(
        id="pnp-no-sign-fix",
        module=6,
        file=FILE,
        function="linear_pnp",
        find="    if np.linalg.det(P[:, :3]) < 0:\n        P = -P\n",
        replace="",
        phrase="det(R) = -1, a reflection",
        mistake="the sign of P not fixed, so R = U V^T is a reflection half the time",
    ),
    Mutant(
        id="pnp-R-transposed",
        module=6,
        file=FILE,
        function="linear_pnp",
        find=RETURN_POSE,
        replace="    C = -R.T @ t\n    return C, R.T\n",
        phrase="R is the transpose of the true rotation",
        mistake="returning R^T (camera to world) for R",
    ),
    Mutant(
        id="pnp-t-for-C",
        module=6,
        file=FILE,
        function="linear_pnp",
        find=RETURN_POSE,
        replace="    return t, R\n",
        phrase="C is the translation t = -R C",
        mistake="returning the translation t for the camera centre C",
    ),
    Mutant(
        id="pnp-centre-sign",
        module=6,
        file=FILE,
        function="linear_pnp",
        find=RETURN_POSE,
        replace="    C = R.T @ t\n    return C, R\n",
        phrase="C has the wrong sign",
        mistake="C = R^T t instead of -R^T t",
    ),
    Mutant(
        id="pnp-t-not-rescaled",
        module=6,
        file=FILE,
        function="linear_pnp",
        find="    t = P[:, 3] / S.mean()\n",
        replace="    t = P[:, 3]\n",
        phrase="times the true centre: divide t by the scale",
        mistake="t read off P without dividing by the scale of its 3x3 part",
    ),
    Mutant(
        id="pnp-pixels-not-normalised",
        module=6,
        file=FILE,
        function="linear_pnp",
        find="    n = to_homogeneous(x) @ np.linalg.inv(K).T\n",
        replace="    n = to_homogeneous(x)\n",
        phrase="normalise the pixels with K^-1",
        mistake="the DLT on pixels (K [R | t] estimated, then read off as [R | t])",
    ),
    Mutant(
        id="pnp-no-degeneracy-check",
        module=6,
        file=FILE,
        function="linear_pnp",
        find=(
            "    if S[10] <= 1e-9 * S[0]:\n"
            "        raise ValueError(\n"
            '            "degenerate configuration: the points do not determine the camera "\n'
            '            "(all on one plane or one line, or repeated?)"\n'
            "        )\n"
        ),
        replace="",
        phrase="with 20 coplanar points returned normally",
        mistake="no check that the points determine the camera (coplanar points)",
    ),
    Mutant(
        id="pnp-threshold-on-squared-error",
        module=6,
        file=FILE,
        function="_reprojection_errors_px",
        find=ERRORS,
        replace="        errors = np.sum((project(K, C, R, X) - x) ** 2, axis=1)\n",
        phrase="as a threshold on the squared error",
        mistake="the threshold compared with the squared reprojection error",
    ),
    Mutant(
        id="pnp-threshold-per-coordinate",
        module=6,
        file=FILE,
        function="_reprojection_errors_px",
        find=ERRORS,
        replace="        errors = np.abs(project(K, C, R, X) - x).max(axis=1)\n",
        phrase="as a threshold on each coordinate on its own",
        mistake="the threshold applied to |du| and |dv| separately (the max-norm)",
    ),
    Mutant(
        id="pnp-no-cheirality",
        module=6,
        file=FILE,
        function="_reprojection_errors_px",
        find="    return np.where(depth(C, R, X) > 0, errors, np.inf)\n",
        replace="    return errors\n",
        phrase="is an outlier whatever its reprojection error",
        mistake="points behind the camera counted as inliers",
    ),
    Mutant(
        id="pnp-ransac-no-refit",
        module=6,
        file=FILE,
        function="pnp_ransac",
        find="            best = inliers\n",
        replace="            best, best_pose = inliers, (C, R)\n",
        also=(
            (
                "    C, R = linear_pnp(X[best], x[best], K)\n    for _ in range(10):\n",
                "    C, R = best_pose\n    for _ in range(0):\n",
            ),
        ),
        phrase="refit on all the inliers",
        mistake="returning the pose of the best sample instead of the refit on its inliers",
    ),
    Mutant(
        id="pnp-ransac-too-few-samples",
        module=6,
        file=FILE,
        function="pnp_ransac",
        find="    while iteration < min(max_iters, needed):\n",
        replace="    while iteration < min(max_iters, needed, 20):\n",
        phrase="more samples than were drawn",
        mistake="a fixed small number of samples (20)",
    ),
    Mutant(
        id="pnp-ransac-global-rng",
        module=6,
        file=FILE,
        function="pnp_ransac",
        find="        sample = rng.choice(n, SAMPLE_SIZE, replace=False)\n",
        replace="        sample = np.random.choice(n, SAMPLE_SIZE, replace=False)\n",
        phrase="drew from numpy's global generator",
        mistake="samples drawn with np.random (the global generator) instead of rng",
    ),
    Mutant(
        id="pnp-ransac-fresh-rng",
        module=6,
        file=FILE,
        function="pnp_ransac",
        find="    rng = check_rng(rng)\n",
        replace="    rng = np.random.default_rng()\n",
        phrase="left the state of its rng unchanged",
        mistake="samples drawn from a fresh generator instead of rng",
    ),
    Mutant(
        id="nlpnp-quaternion-not-normalised",
        module=6,
        file=FILE,
        function="nonlinear_pnp",
        find=(
            "    def residuals(params):\n"
            "        R = rotation_from_quaternion(params[3:])  # normalises q\n"
        ),
        replace=(
            "    def rotation(q):\n"
            "        w, a, b, c = q\n"
            "        return np.array(\n"
            "            [\n"
            "                [1 - 2 * (b * b + c * c), 2 * (a * b - c * w), 2 * (a * c + b * w)],\n"
            "                [2 * (a * b + c * w), 1 - 2 * (a * a + c * c), 2 * (b * c - a * w)],\n"
            "                [2 * (a * c - b * w), 2 * (b * c + a * w), 1 - 2 * (a * a + b * b)],\n"
            "            ]\n"
            "        )\n"
            "\n"
            "    def residuals(params):\n"
            "        R = rotation(params[3:])\n"
        ),
        also=(
            (
                "    R = rotation_from_quaternion(solution.x[3:])\n",
                "    R = rotation(solution.x[3:])\n",
            ),
        ),
        phrase="the rotation formula of a quaternion of squared length",
        mistake="R built from the quaternion without normalising it (q / |q|)",
    ),
    Mutant(
        id="nlpnp-few-iterations",
        module=6,
        file=FILE,
        function="nonlinear_pnp",
        find='method="lm", x_scale="jac", xtol=1e-12, ftol=1e-12, gtol=1e-12',
        replace='method="lm", x_scale="jac", max_nfev=10',
        phrase="a second call, started from the pose it returned",
        mistake="stopping the least squares after a few iterations",
    ),
]
