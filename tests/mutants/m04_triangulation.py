"""Mistakes in module 4, triangulation and cheirality (solutions/sfm/triangulation.py)."""

from . import Mutant

FILE = "sfm/triangulation.py"
TRIANGULATE = "linear_triangulation"
DISAMBIGUATE = "disambiguate_camera_pose"
DEPTH2 = '    depth2 = np.einsum("mnj,mj->mn", Xs - Cs[:, None, :], Rs[:, 2])  # r3 . (X - C)\n'

MUTANTS = [
    Mutant(
        id="not-dehomogenised",
        module=4,
        file=FILE,
        function=TRIANGULATE,
        find="    return X_h[:, :3] / w[:, None]\n",
        replace="    return X_h[:, :3]\n",
        phrase="divide the homogeneous solution",
        mistake="returning the first three coordinates of the unit homogeneous X",
    ),
    Mutant(
        id="centre-as-translation-in-P",
        module=4,
        file=FILE,
        function=TRIANGULATE,
        find=(
            "    for P, x in ((projection_matrix(K, C1, R1), x1), "
            "(projection_matrix(K, C2, R2), x2)):\n"
        ),
        replace=(
            "    P1 = K @ np.hstack([R1, C1[:, None]])\n"
            "    P2 = K @ np.hstack([R2, C2[:, None]])\n"
            "    for P, x in ((P1, x1), (P2, x2)):\n"
        ),
        phrase="P = K [R | C]",
        mistake="P = K [R | C]: the camera centre taken for the translation t = -R C",
    ),
    Mutant(
        id="three-equations",
        module=4,
        file=FILE,
        function=TRIANGULATE,
        find="    A = np.stack(rows, axis=1)  # (N, 4, 4)\n",
        replace="    A = np.stack(rows[:3], axis=1)\n",
        phrase="the v equation of view 2 is missing",
        mistake="the DLT on three equations (v of view 2 left out): exact, but noisier",
    ),
    Mutant(
        id="points-flipped-in-front",
        module=4,
        file=FILE,
        function=TRIANGULATE,
        find="    return X_h[:, :3] / w[:, None]\n",
        replace=(
            "    X = X_h[:, :3] / w[:, None]\n    return X * np.where(X[:, 2:] < 0, -1.0, 1.0)\n"
        ),
        phrase="it returned +X, in front",
        mistake="flipping the points behind camera 1 to its front",
    ),
    Mutant(
        id="no-baseline-check",
        module=4,
        file=FILE,
        function=TRIANGULATE,
        find=(
            "    if np.linalg.norm(C1 - C2) <= 1e-12 * max(1.0, np.linalg.norm(C1), "
            "np.linalg.norm(C2)):\n"
            '        raise ValueError("C1 and C2 are the same point: with no baseline nothing '
            'triangulates")\n'
        ),
        replace="",
        phrase="with C1 = C2 (no baseline) returned normally",
        mistake="triangulating with no baseline (C1 = C2) instead of raising ValueError",
    ),
    Mutant(
        id="no-parallel-check",
        module=4,
        file=FILE,
        function=TRIANGULATE,
        find="""    if np.any(parallel):
        raise ValueError(
            f"correspondence {int(np.argmax(parallel))} has parallel rays: its point is at "
            "infinity and cannot be triangulated"
        )
""",
        replace="",
        phrase="with a match with parallel rays returned normally",
        mistake="dividing by w = 0 for a point at infinity instead of raising ValueError",
    ),
    Mutant(
        id="only-points-in-front-returned",
        module=4,
        file=FILE,
        function=DISAMBIGUATE,
        find="    return Cs[best].copy(), Rs[best].copy(), Xs[best].copy()\n",
        replace=(
            "    front = (depth1[best] > 0) & (depth2[best] > 0)\n"
            "    return Cs[best].copy(), Rs[best].copy(), Xs[best][front]\n"
        ),
        phrase="return all the points of the chosen candidate",
        mistake="returning only the points in front of both cameras",
    ),
    Mutant(
        id="cheirality-camera-2-only",
        module=4,
        file=FILE,
        function=DISAMBIGUATE,
        find="    counts = np.sum((depth1 > 0) & (depth2 > 0), axis=1)\n",
        replace="    counts = np.sum(depth2 > 0, axis=1)\n",
        phrase="check camera 1 too",
        mistake="cheirality tested in camera 2 only",
    ),
    Mutant(
        id="cheirality-camera-1-only",
        module=4,
        file=FILE,
        function=DISAMBIGUATE,
        find="    counts = np.sum((depth1 > 0) & (depth2 > 0), axis=1)\n",
        replace="    counts = np.sum(depth1 > 0, axis=1)\n",
        phrase="check camera 2 too",
        mistake="cheirality tested in camera 1 only",
    ),
    Mutant(
        id="depth-without-centre",
        module=4,
        file=FILE,
        function=DISAMBIGUATE,
        find=DEPTH2,
        replace='    depth2 = np.einsum("mnj,mj->mn", Xs, Rs[:, 2])\n',
        phrase="(C not subtracted)",
        mistake="the depth in camera 2 as r3 X, without subtracting C",
    ),
    Mutant(
        id="depth-with-column-of-R",
        module=4,
        file=FILE,
        function=DISAMBIGUATE,
        find=DEPTH2,
        replace='    depth2 = np.einsum("mnj,mj->mn", Xs - Cs[:, None, :], Rs[:, :, 2])\n',
        phrase="with the third column of R",
        mistake="the depth in camera 2 with the third column of R instead of its third row",
    ),
    Mutant(
        id="depth-centre-as-translation",
        module=4,
        file=FILE,
        function=DISAMBIGUATE,
        find=DEPTH2,
        replace='    depth2 = np.einsum("mnj,mj->mn", Xs, Rs[:, 2]) + Cs[:, None, 2]\n',
        phrase="C used as the translation",
        mistake="the depth in camera 2 as (R X + C)_z: the centre taken for the translation",
    ),
    Mutant(
        id="ties-not-detected",
        module=4,
        file=FILE,
        function=DISAMBIGUATE,
        find="    if np.sum(counts == counts[best]) > 1:\n",
        replace="    if False:\n",
        phrase="tied with 1 point each in front of both cameras returned normally",
        mistake="a tie between two candidates settled by argmax instead of ValueError",
    ),
    Mutant(
        id="no-checks-on-the-counts",
        module=4,
        file=FILE,
        function=DISAMBIGUATE,
        find="    if counts[best] == 0:\n",
        replace="    if False:\n",
        also=(("    if np.sum(counts == counts[best]) > 1:\n", "    if False:\n"),),
        phrase="no point in front of both cameras for any candidate returned normally",
        mistake="plain argmax: a pose chosen even when no candidate has a point in front",
    ),
]
