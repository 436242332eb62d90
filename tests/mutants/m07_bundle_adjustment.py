"""Mistakes in module 7, bundle adjustment (solutions/sfm/bundle_adjustment.py)."""

from . import Mutant

FILE = "sfm/bundle_adjustment.py"
DELTA_POINT = '        delta_point = -np.einsum("pij,pj->pi", L_inv_T @ L_inv, rhs)\n'

MUTANTS = [
    Mutant(
        id="ba-visibility-transposed",
        module=7,
        file=FILE,
        function="build_visibility_matrix",
        find=(
            "    V = np.zeros((n_points, n_cameras), dtype=bool)\n"
            "    V[point_idx, camera_idx] = True\n"
        ),
        replace=(
            "    V = np.zeros((n_cameras, n_points), dtype=bool)\n"
            "    V[camera_idx, point_idx] = True\n"
        ),
        phrase="rows are points and columns are cameras",
        mistake="the visibility matrix with cameras as rows (n_cameras, n_points)",
    ),
    Mutant(
        id="ba-negative-index-wraps",
        module=7,
        file=FILE,
        function="_check_indices",
        find="    if array.min() < 0 or array.max() >= n:\n",
        replace="    if array.max() >= n:\n",
        phrase="a negative camera index (-1 would wrap around)",
        mistake="no check for negative indices (numpy wraps -1 around to the last camera)",
    ),
    Mutant(
        id="ba-jacobian-centre-sign",
        module=7,
        file=FILE,
        function="reprojection_jacobians",
        find="    J_cam = np.concatenate([J_rotation, -J_point], axis=1)  # (2, 6, O)\n",
        replace="    J_cam = np.concatenate([J_rotation, J_point], axis=1)  # (2, 6, O)\n",
        phrase="the centre part of J_cam has the wrong sign",
        mistake="d uv / d C = +d uv / d X (the sign of d Y / d C = -R lost)",
    ),
    Mutant(
        id="ba-jacobian-rotation-sign",
        module=7,
        file=FILE,
        function="reprojection_jacobians",
        find=(
            "            Y[1] * a[2] - Y[2] * a[1],\n"
            "            Y[2] * a[0] - Y[0] * a[2],\n"
            "            Y[0] * a[1] - Y[1] * a[0],\n"
        ),
        replace=(
            "            a[1] * Y[2] - a[2] * Y[1],\n"
            "            a[2] * Y[0] - a[0] * Y[2],\n"
            "            a[0] * Y[1] - a[1] * Y[0],\n"
        ),
        phrase="the rotation part of J_cam has the wrong sign",
        mistake="d Y / d omega = +[Y]x instead of -[Y]x",
    ),
    Mutant(
        id="ba-rotation-added",
        module=7,
        file=FILE,
        function="bundle_adjustment",
        find="        new_Rs = rotation_exp(delta_cam[:, :3]) @ Rs\n",
        replace=(
            "        w = delta_cam[:, :3]\n"
            "        skew = np.zeros((n_cameras, 3, 3))\n"
            "        skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]\n"
            "        skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]\n"
            "        new_Rs = Rs + skew @ Rs\n"
        ),
        phrase="the returned rotations are not rotations",
        mistake="R <- R + [omega]x R (the first-order update, not a rotation)",
    ),
    Mutant(
        id="ba-no-scale-gauge",
        module=7,
        file=FILE,
        function="bundle_adjustment",
        find="        free[k, 3 + scale_gauge[1]] = False\n",
        replace="",
        phrase="the scale is not held",
        mistake="a missing scale gauge: only the fixed camera is held",
    ),
    Mutant(
        id="ba-gauge-camera-held-whole",
        module=7,
        file=FILE,
        function="bundle_adjustment",
        find="        free[k, 3 + scale_gauge[1]] = False\n",
        replace="        free[k, 3:] = False\n",
        phrase="is held but only one coordinate of its centre should be",
        mistake="holding the whole centre of the gauge camera k, not one coordinate",
    ),
    Mutant(
        id="ba-fixed-cameras-ignored",
        module=7,
        file=FILE,
        function="bundle_adjustment",
        find="    free[fixed] = False\n",
        replace="    free[0] = False\n",
        phrase="fixed camera 1 changed",
        mistake="always holding camera 0, whatever fixed_cameras says",
    ),
    Mutant(
        id="ba-decrease-after-update",
        module=7,
        file=FILE,
        function="bundle_adjustment",
        find=(
            "            decrease = (cost - new_cost) / cost if cost > 0 else 0.0\n"
            "            Cs, Rs, X, cost = new_Cs, new_Rs, new_X, new_cost\n"
        ),
        replace=(
            "            Cs, Rs, X, cost = new_Cs, new_Rs, new_X, new_cost\n"
            "            decrease = (cost - new_cost) / cost if cost > 0 else 0.0\n"
        ),
        phrase="stopped before the minimum",
        mistake="the relative decrease computed after the cost is updated (always 0: stops "
        "after the first accepted step)",
    ),
    Mutant(
        id="ba-error-is-rms",
        module=7,
        file=FILE,
        function="bundle_adjustment",
        find="    initial_error = float(np.mean(np.linalg.norm(residuals, axis=0)))\n",
        replace="    initial_error = float(np.sqrt(np.mean(np.sum(residuals**2, axis=0))))\n",
        phrase="(the RMS?)",
        mistake="info['initial_error_px'] as the RMS error, not the mean Euclidean error",
    ),
    Mutant(
        id="ba-cost-without-half",
        module=7,
        file=FILE,
        function="bundle_adjustment",
        find="    cost = 0.5 * float(np.sum(residuals**2))\n",
        replace="    cost = float(np.sum(residuals**2))\n",
        also=(
            (
                "        new_cost = 0.5 * float(np.sum(new[0] ** 2))\n",
                "        new_cost = float(np.sum(new[0] ** 2))\n",
            ),
        ),
        phrase="(the sum of squares without the 1/2?)",
        mistake="the cost as the sum of squared residuals, without the 1/2",
    ),
    Mutant(
        id="ba-history-skips-refused",
        module=7,
        file=FILE,
        function="bundle_adjustment",
        find=(
            "        else:  # refused: a shorter step, nearer the gradient direction\n"
            "            history.append(cost)\n"
        ),
        replace="        else:  # refused: a shorter step, nearer the gradient direction\n",
        phrase="should hold iterations + 1",
        mistake="no entry in cost_history for a refused step",
    ),
    Mutant(
        id="ba-history-records-refused-cost",
        module=7,
        file=FILE,
        function="bundle_adjustment",
        find=(
            "        else:  # refused: a shorter step, nearer the gradient direction\n"
            "            history.append(cost)\n"
        ),
        replace=(
            "        else:  # refused: a shorter step, nearer the gradient direction\n"
            "            history.append(new_cost)\n"
        ),
        phrase="info['cost_history'] increases",
        mistake="recording the cost of a refused step in cost_history",
    ),
    Mutant(
        id="ba-dense-normal-matrix",
        module=7,
        file=FILE,
        function="bundle_adjustment",
        find=DELTA_POINT,
        replace=(
            DELTA_POINT + "        # The whole damped J^T J, dense, solved at once.\n"
            '        W = np.einsum("rao,rbo->oab", J_cam, J_point)\n'
            "        n_par = 6 * n_cameras + 3 * n_points\n"
            "        H = np.zeros((n_par, n_par))\n"
            "        cam = 6 * camera_idx[:, None] + np.arange(6)\n"
            "        pnt = 6 * n_cameras + 3 * point_idx[:, None] + np.arange(3)\n"
            "        for i in range(n_cameras):\n"
            "            H[6 * i : 6 * i + 6, 6 * i : 6 * i + 6] = U[i]\n"
            "        for j in range(n_points):\n"
            "            H[pnt[first_of_point[j], 0] : pnt[first_of_point[j], 0] + 3, "
            "pnt[first_of_point[j], 0] : pnt[first_of_point[j], 0] + 3] = V[j]\n"
            "        np.add.at(H, (cam[:, :, None], pnt[:, None, :]), W)\n"
            "        np.add.at(H, (pnt[:, :, None], cam[:, None, :]), W.transpose(0, 2, 1))\n"
            "        H += damping * np.diag(np.concatenate([D_cam.ravel(), D_point.ravel()]))\n"
            "        keep = np.concatenate([free, np.ones(3 * n_points, dtype=bool)])\n"
            "        g = np.concatenate([g_cam.ravel(), g_point.ravel()])\n"
            "        delta = np.zeros(n_par)\n"
            "        delta[keep] = np.linalg.solve(H[np.ix_(keep, keep)], -g[keep])\n"
            "        delta_cam = delta[: 6 * n_cameras].reshape(n_cameras, 6)\n"
            "        delta_point = delta[6 * n_cameras :].reshape(n_points, 3)\n"
        ),
        phrase="grows about as the square of the observations",
        mistake="forming and solving the whole J^T J densely (no Schur complement)",
    ),
]
