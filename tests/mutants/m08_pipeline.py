"""Mistakes in module 8, the incremental pipeline (solutions/sfm/pipeline.py)."""

from . import Mutant

FILE = "sfm/pipeline.py"

MUTANTS = [
    Mutant(
        id="pipeline-pair-arguments-swapped",
        module=8,
        file=FILE,
        function="ransac_on_all_pairs",
        find="get_inliers_ransac(x_i, x_j, threshold=threshold, rng=rng)",
        replace="get_inliers_ransac(x_j, x_i, threshold=threshold, rng=rng)",
        phrase="satisfies x_i^T F x_j = 0",
        mistake="RANSAC called with the two images swapped: the pair's F is F^T",
    ),
    Mutant(
        id="pipeline-min-matches-ignored",
        module=8,
        file=FILE,
        function="ransac_on_all_pairs",
        find="        if len(rows) < max(8, min_matches):\n",
        replace="        if len(rows) < 8:\n",
        phrase="the pairs should be",
        mistake="min_matches not used: every pair with 8 matches is kept",
    ),
    Mutant(
        id="pipeline-ransac-rng-not-passed",
        module=8,
        file=FILE,
        function="ransac_on_all_pairs",
        find="get_inliers_ransac(x_i, x_j, threshold=threshold, rng=rng)",
        replace="get_inliers_ransac(x_i, x_j, threshold=threshold)",
        phrase="did not draw from the rng",
        mistake="RANSAC on the pairs draws from a fresh generator, not from rng",
    ),
    Mutant(
        id="pipeline-initial-pair-most-inliers",
        module=8,
        file=FILE,
        function="choose_initial_pair",
        find="    wide = [key for key, angle in angles.items() if angle >= min_angle_deg]\n",
        replace="    wide = list(angles)\n",
        phrase="although its median triangulation angle is",
        mistake="the initial pair with the most inliers, whatever its baseline",
    ),
    Mutant(
        id="pipeline-no-nonlinear-pnp",
        module=8,
        file=FILE,
        function="register",
        find="        C, R = nonlinear_pnp(X[inliers], x[inliers], self.K, C, R)\n",
        replace="",
        phrase="did not change the error",
        mistake="nonlinear PnP not run after PnP RANSAC",
    ),
    Mutant(
        id="pipeline-no-ba-after-registration",
        module=8,
        file=FILE,
        function="reconstruct",
        find=(
            '            if bundle_adjust == "each":\n'
            "                builder.bundle_adjust()\n"
            "                builder.filter()\n"
        ),
        replace="",
        phrase="not a minimum of the reprojection error",
        mistake="bundle adjustment only on the initial pair, never after a registration",
    ),
    Mutant(
        id="pipeline-ba-gauge-second-camera",
        module=8,
        file=FILE,
        function="bundle_adjust",
        find="self.K, camera, point, uv, (0,))",
        replace="self.K, camera, point, uv, (1,))",
        phrase="the first registered image is the world frame",
        mistake="bundle adjustment holds the second camera of the initial pair, not the first",
    ),
    Mutant(
        id="pipeline-translation-for-centre",
        module=8,
        file=FILE,
        function="result",
        find="C=np.array([self.cameras[i][0] for i in self.order]),",
        replace="C=np.array([-self.cameras[i][1] @ self.cameras[i][0] for i in self.order]),",
        phrase="you returned the translation t = -R C as the centre",
        mistake="the translation t = -R C returned as the camera centre",
    ),
    Mutant(
        id="pipeline-rotation-transposed",
        module=8,
        file=FILE,
        function="result",
        find="R=np.array([self.cameras[i][1] for i in self.order]),",
        replace="R=np.array([self.cameras[i][1].T for i in self.order]),",
        phrase="you returned R^T (camera to world)",
        mistake="the camera-to-world rotation R^T returned for R",
    ),
    Mutant(
        id="pipeline-degenerate-pairs-start",
        module=8,
        file=FILE,
        function="choose_initial_pair",
        find='    general = {key: pm for key, pm in pairs.items() if pm.config == "general"}\n',
        replace="    general = dict(pairs)\n",
        phrase="classify_pair finds every pair planar",
        mistake="the pairs' geometry ignored: a planar pair starts the reconstruction",
    ),
]
