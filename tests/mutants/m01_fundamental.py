"""Mistakes in module 1, the fundamental matrix (solutions/sfm/fundamental.py)."""

from . import Mutant

FILE = "sfm/fundamental.py"

MUTANTS = [
    Mutant(
        id="rms-distance",
        module=1,
        file=FILE,
        function="normalize_points",
        find="mean_distance = np.linalg.norm(x - centroid, axis=1).mean()",
        replace="mean_distance = np.sqrt((np.linalg.norm(x - centroid, axis=1) ** 2).mean())",
        phrase="you scaled the RMS distance",
        mistake="normalising the RMS distance to sqrt 2 instead of the mean distance",
    ),
    Mutant(
        id="per-axis-std",
        module=1,
        file=FILE,
        function="normalize_points",
        find=(
            "    s = np.sqrt(2.0) / mean_distance\n"
            "    T = np.array([[s, 0.0, -s * centroid[0]], [0.0, s, -s * centroid[1]], "
            "[0.0, 0.0, 1.0]])\n"
        ),
        replace=(
            "    s = 1.0 / x.std(axis=0)\n"
            "    T = np.array([[s[0], 0.0, -s[0] * centroid[0]], [0.0, s[1], -s[1] * centroid[1]], "
            "[0.0, 0.0, 1.0]])\n"
        ),
        phrase="you scaled each axis to unit std",
        mistake="scaling each axis to unit standard deviation instead of one common scale",
    ),
    Mutant(
        id="modifies-input",
        module=1,
        file=FILE,
        function="normalize_points",
        find="    return s * (x - centroid), T\n",
        replace="    x -= centroid\n    x *= s\n    return x, T\n",
        phrase="normalize_points (course/sfm/fundamental.py) modified its argument x in place",
        mistake="normalising the caller's array in place",
    ),
    Mutant(
        id="no-hartley",
        module=1,
        file=FILE,
        function="estimate_fundamental_matrix",
        find="    x1n, T1 = normalize_points(x1)\n    x2n, T2 = normalize_points(x2)\n",
        replace="    x1n, T1 = x1, np.eye(3)\n    x2n, T2 = x2, np.eye(3)\n",
        phrase="missing Hartley normalisation",
        mistake="the 8-point algorithm on raw pixels",
    ),
    Mutant(
        id="normalisation-not-undone",
        module=1,
        file=FILE,
        function="estimate_fundamental_matrix",
        find="    F = T2.T @ F @ T1\n",
        replace="",
        phrase="the normalisation is not undone",
        mistake="returning the F of the normalised points (T2^T F T1 missing)",
    ),
    Mutant(
        id="no-rank-2",
        module=1,
        file=FILE,
        function="estimate_fundamental_matrix",
        find="    F = U @ np.diag([S[0], S[1], 0.0]) @ Vt\n",
        replace="    F = U @ np.diag([S[0], S[1], S[2]]) @ Vt\n",
        phrase="projected to rank 2",
        mistake="no rank-2 step",
    ),
    Mutant(
        id="F-transposed",
        module=1,
        file=FILE,
        function="estimate_fundamental_matrix",
        find="    return F / np.linalg.norm(F)\n",
        replace="    return F.T / np.linalg.norm(F)\n",
        phrase="you returned F^T",
        mistake="returning F^T (the constraint x1^T F x2 = 0)",
    ),
    Mutant(
        id="lines-F-transposed",
        module=1,
        file=FILE,
        function="epipolar_lines",
        find="    lines = to_homogeneous(x1) @ F.T\n",
        replace="    lines = to_homogeneous(x1) @ F\n",
        phrase="you computed F^T x1",
        mistake="epipolar lines F^T x1 instead of F x1",
    ),
    Mutant(
        id="lines-not-normalised",
        module=1,
        file=FILE,
        function="epipolar_lines",
        find="    return lines / norm\n",
        replace="    return lines\n",
        phrase="lines should have a^2 + b^2 = 1",
        mistake="epipolar lines not scaled to a^2 + b^2 = 1",
    ),
    Mutant(
        id="squared-sampson",
        module=1,
        file=FILE,
        function="sampson_distance",
        find="    return np.abs(residual) / np.sqrt(gradient_sq)\n",
        replace="    return residual**2 / gradient_sq\n",
        phrase="this is the squared Sampson error",
        mistake="the squared Sampson error",
    ),
    Mutant(
        id="one-sided-sampson",
        module=1,
        file=FILE,
        function="sampson_distance",
        find=(
            "    gradient_sq = lines2[:, 0] ** 2 + lines2[:, 1] ** 2 + lines1[:, 0] ** 2 + "
            "lines1[:, 1] ** 2\n"
        ),
        replace="    gradient_sq = lines2[:, 0] ** 2 + lines2[:, 1] ** 2\n",
        phrase="the denominator needs the gradients in both images",
        mistake="the Sampson denominator with the gradient in one image only",
    ),
]
