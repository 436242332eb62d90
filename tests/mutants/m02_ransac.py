"""Mistakes in module 2, RANSAC (solutions/sfm/ransac.py)."""

from . import Mutant

FILE = "sfm/ransac.py"

MUTANTS = [
    Mutant(
        id="threshold-on-squared-distance",
        module=2,
        file=FILE,
        function="get_inliers_ransac",
        find="            best, best_cost = distances <= threshold, cost\n",
        replace="            best, best_cost = distances**2 <= threshold, cost\n",
        also=(
            (
                "        inliers = sampson_distance(F, x1, x2) <= threshold\n",
                "        inliers = sampson_distance(F, x1, x2) ** 2 <= threshold\n",
            ),
        ),
        phrase="the squared distance?",
        mistake="the threshold compared with the squared Sampson distance",
    ),
    Mutant(
        id="no-refit",
        module=2,
        file=FILE,
        function="get_inliers_ransac",
        find="            best, best_cost = distances <= threshold, cost\n",
        replace="            best, best_cost, best_F = distances <= threshold, cost, F\n",
        also=(("    return F, best\n", "    return best_F, best\n"),),
        phrase="refit F on all the inliers",
        mistake="returning the best sample's F instead of the refit on all inliers",
    ),
    Mutant(
        id="too-few-samples",
        module=2,
        file=FILE,
        function="get_inliers_ransac",
        find="    while iteration < min(max_iters, needed):\n",
        replace="    while iteration < min(max_iters, needed, 20):\n",
        phrase="does the loop draw enough samples?",
        mistake="a fixed small number of samples (20)",
    ),
    Mutant(
        id="rng-ignored",
        module=2,
        file=FILE,
        function="get_inliers_ransac",
        find="    rng = check_rng(rng)\n",
        replace="    rng = np.random.default_rng()\n",
        phrase="draw samples with rng",
        mistake="drawing samples from a fresh generator instead of rng",
    ),
]
