"""The mistake table: every hint the autograder gives is proven by a mutant.

A row is a :class:`Mutant`: a small change to one reference function that makes one
mistake a student really makes, the module it belongs to, and the phrase that the
autograder's failure message must contain when a student's file makes that mistake.
Each module has its own file here (``m01_fundamental.py`` ...) with a ``MUTANTS`` list;
:data:`MUTANTS` is all of them in syllabus order.

``python -m tests.mutants`` grades every mutant and prints the mutation score per module
(``tests/test_mutants.py`` runs the same and checks every row).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Mutant:
    """One student mistake, as a change to the reference.

    ``find`` must occur exactly once in the reference ``file`` (a path below
    ``solutions/``, e.g. ``"sfm/fundamental.py"``), inside ``function``; the mutant is
    the reference with it replaced by ``replace`` (and likewise for the pairs in
    ``also``, for a mistake that needs more than one change). ``phrase`` is what the failure
    message of a test of ``module`` must contain; no failure message may contain the
    phrase of another mistake.
    """

    id: str
    module: int
    file: str
    function: str
    find: str
    replace: str
    phrase: str
    mistake: str
    also: tuple[tuple[str, str], ...] = ()  # further (find, replace) pairs, same rules

    def changes(self) -> list[tuple[str, str]]:
        return [(self.find, self.replace), *self.also]


def _collect() -> list[Mutant]:
    rows: list[Mutant] = []
    for path in sorted(Path(__file__).parent.glob("m[0-9][0-9]_*.py")):
        rows += importlib.import_module(f"{__name__}.{path.stem}").MUTANTS
    return rows


MUTANTS: list[Mutant] = _collect()

# What the README's "How the autograder grades" says the tests name, item by item, and
# the rows that prove it (tests/test_mutants.py checks the two agree).
CLAIMS: dict[str, tuple[str, ...]] = {
    "no Hartley normalisation": ("no-hartley",),
    "the normalisation not undone": ("normalisation-not-undone",),
    "a missing rank-2 step": ("no-rank-2",),
    "the squared or one-sided Sampson error": ("squared-sampson", "one-sided-sampson"),
    "`F^T` for `F`": ("F-transposed", "lines-F-transposed"),
    "no refit on the inliers": ("no-refit", "pnp-ransac-no-refit"),
    "a threshold on the wrong quantity": (
        "threshold-on-squared-distance",
        "pnp-threshold-on-squared-error",
        "pnp-threshold-per-coordinate",
    ),
    "too few RANSAC samples": ("too-few-samples", "pnp-ransac-too-few-samples"),
    "the translation taken for the camera centre": (
        "translation-for-centre",
        "pnp-t-for-C",
        "pipeline-translation-for-centre",
    ),
    "`R^T` for `R`": (
        "R-transposed",
        "pnp-R-transposed",
        "pipeline-rotation-transposed",
        "rays-rotation-transposed",
        "6d-rows",
    ),
    "`det(R) = -1`": ("no-det-fix", "pnp-no-sign-fix", "6d-b3-reflected"),
    "cheirality tested in one camera only": (
        "cheirality-camera-1-only",
        "cheirality-camera-2-only",
    ),
    "a rotation that is not orthonormal": ("pnp-not-orthonormal", "ba-rotation-added"),
    "a quaternion not normalised": ("nlpnp-quaternion-not-normalised",),
    "an error in one view only": ("nt-view-1-only", "nt-view-2-only"),
    "a wrong Jacobian sign": (
        "nt-jacobian-sign",
        "ba-jacobian-centre-sign",
        "ba-jacobian-rotation-sign",
    ),
    "a missing scale gauge": ("ba-no-scale-gauge",),
    "the pixel corner for its centre": ("rays-pixel-corner",),
    "the OpenCV camera for OpenGL's": ("rays-opencv-camera",),
    "normalised ray directions": ("rays-normalised",),
    "the encoding's terms out of order": ("encoding-sines-first", "encoding-per-coordinate"),
    "frequencies without pi or off by one octave": ("encoding-no-pi", "encoding-top-frequency"),
    "offsets shared by rays or strata": ("offsets-shared-by-rays", "offsets-shared-by-strata"),
    "transmittance that includes the current sample": ("transmittance-inclusive",),
    "delta not scaled by `|d|`": ("delta-not-scaled",),
    "no 1e10 last delta": ("no-last-delta",),
    "a wrong white background": ("white-always", "white-double-counted", "white-added-to-depth"),
    "NaN on all-zero weights": ("pdf-zero-weights-nan",),
    "fine samples that carry gradients": ("pdf-not-detached",),
    "density that can go negative": ("density-negative",),
    "a density dead at initialisation": ("density-relu-dead",),
    "a density that depends on the view direction": ("density-sees-direction",),
    "a missing skip connection": ("skip-missing",),
    "the coarse loss left out": ("coarse-loss-left-out",),
    "gradients not zeroed": ("gradients-not-zeroed",),
    "b1 or b2 not normalised": ("6d-b1-not-normalised", "6d-b2-not-normalised"),
    "b2 not orthogonalised": ("6d-b2-not-orthogonalised",),
    "distortion applied in pixels": ("distortion-in-pixels",),
    "distortion in the wrong direction": (
        "undistort-divides",
        "forward-distort-for-undistort",
        "project-undistort-for-distort",
    ),
    "an inverse distortion by one division": ("distort-one-division",),
    "the y sign of the OpenGL camera": ("camera-y-not-flipped", "project-y-not-flipped"),
    "residuals that do not start at zero": ("offsets-random-init",),
    "a rotation residual not added to the identity": ("rotation-residual-without-identity",),
    "`t_a` and `t_b` swapped or of the wrong sign": ("closest-t-swapped", "closest-t-sign"),
    "NaN for parallel rays": ("closest-not-clamped",),
    "no `t > 0` mask": ("prd-no-t-mask",),
    "the distance in one image only": ("prd-one-side",),
    "each closest point compared in its own image": ("prd-wrong-image",),
    "a curriculum that is not cumulative": ("curriculum-not-cumulative",),
    "a start step off by one": (
        "curriculum-start-exclusive",
        "curriculum-stage-start-exclusive",
    ),
    "an input array changed in place": ("modifies-input",),
}
