"""Mistakes in module 13, the projected ray distance and the curriculum
(solutions/scnerf/prd.py, solutions/scnerf/curriculum.py)."""

from . import Mutant

PRD = "scnerf/prd.py"
CURRICULUM = "scnerf/curriculum.py"

_T_A = "    t_a = (b * e - c * d) / denominator\n"
_T_B = "    t_b = (a * e - b * d) / denominator\n"
_GROUPS_STARTED = "if start <= step]\n"
_START_EXCLUSIVE = "a stage's start step exclusive (start < step): off by one"

MUTANTS = [
    Mutant(
        id="closest-t-swapped",
        module=13,
        file=PRD,
        function="closest_points_between_rays",
        find=_T_A,
        replace=_T_A.replace("t_a", "t_b"),
        also=((_T_B, _T_B.replace("t_b", "t_a")),),
        phrase="t_a and t_b are swapped",
        mistake="the formulas of t_a and t_b exchanged",
    ),
    Mutant(
        id="closest-t-sign",
        module=13,
        file=PRD,
        function="closest_points_between_rays",
        find="    w = o_a - o_b\n",
        replace="    w = o_b - o_a\n",
        phrase="t_a and t_b have the wrong sign",
        mistake="w = o_b - o_a: both t of the wrong sign",
    ),
    Mutant(
        id="closest-not-clamped",
        module=13,
        file=PRD,
        function="closest_points_between_rays",
        find="    denominator = torch.clamp(a * c - b * b, min=PARALLEL_EPS * a * c)\n",
        replace="    denominator = a * c - b * b\n",
        phrase="D = a c - b^2 vanishes for parallel rays",
        mistake="no clamp on D: NaN for parallel rays",
    ),
    Mutant(
        id="prd-no-t-mask",
        module=13,
        file=PRD,
        function="projected_ray_distance",
        find="    valid = (t_a > 0) & (t_b > 0) & torch.isfinite(distance)\n",
        replace="    valid = torch.isfinite(distance)\n",
        phrase="it is defined only where t_a > 0 and t_b > 0",
        mistake="no t > 0 mask: a distance for rays that meet behind a camera",
    ),
    Mutant(
        id="prd-one-side",
        module=13,
        file=PRD,
        function="projected_ray_distance",
        find="    distance = 0.5 * (error_a + error_b)\n",
        replace="    distance = error_a\n",
        phrase="it holds only one image's term",
        mistake="the distance measured in image A only, not averaged over both images",
    ),
    Mutant(
        id="prd-wrong-image",
        module=13,
        file=PRD,
        function="projected_ray_distance",
        find="camera.project(torch.cat([x_b, x_a]),",
        replace="camera.project(torch.cat([x_a, x_b]),",
        phrase="each closest point is projected into its own image",
        mistake="pi_A(x_A) and pi_B(x_B): each closest point compared in its own image",
    ),
    Mutant(
        id="curriculum-not-cumulative",
        module=13,
        file=CURRICULUM,
        function="groups",
        find=_GROUPS_STARTED,
        replace="if stage == self.stage(step)]\n",
        phrase="earlier stages stay on",
        mistake="only the latest stage's groups train",
    ),
    Mutant(
        id="curriculum-start-exclusive",
        module=13,
        file=CURRICULUM,
        function="groups",
        find=_GROUPS_STARTED,
        replace="if start < step]\n",
        phrase="a stage trains from its start step on",
        mistake=_START_EXCLUSIVE,
    ),
    Mutant(
        id="curriculum-stage-start-exclusive",
        module=13,
        file=CURRICULUM,
        function="stage",
        find="if start <= step][-1]",
        replace="if start < step][-1]",
        phrase="a stage trains from its start step on",
        mistake=_START_EXCLUSIVE,
    ),
]
