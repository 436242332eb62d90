"""Mistakes in module 12, the self-calibrating camera (solutions/scnerf/camera.py)."""

from . import Mutant

FILE = "scnerf/camera.py"

_B2 = "    b2 = F.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1)\n"
_UNDISTORT_IN_FORWARD = (
    "        n_u = undistort_normalized(torch.stack([x, y], dim=-1), self.distortion())\n"
)
_D_CAM = "        d_cam = torch.stack([n_u[:, 0], -n_u[:, 1], -torch.ones_like(x)], dim=-1)\n"
_Y_FLIPPED = "the y of the OpenGL camera not flipped: d_c = (n_u.x, n_u.y, -1)"

MUTANTS = [
    Mutant(
        id="6d-rows",
        module=12,
        file=FILE,
        function="rotation_6d_to_matrix",
        find="    return torch.stack([b1, b2, b3], dim=-1)\n",
        replace="    return torch.stack([b1, b2, b3], dim=-2)\n",
        phrase="they must be its columns",
        mistake="b1, b2, b3 stacked as the rows of R: R^T",
    ),
    Mutant(
        id="6d-b1-not-normalised",
        module=12,
        file=FILE,
        function="rotation_6d_to_matrix",
        find="    b1 = F.normalize(a1, dim=-1)\n",
        replace="    b1 = a1\n",
        phrase="b1 is not normalised",
        mistake="b1 = a1 without normalising it",
    ),
    Mutant(
        id="6d-b2-not-normalised",
        module=12,
        file=FILE,
        function="rotation_6d_to_matrix",
        find=_B2,
        replace="    b2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1\n",
        phrase="b2 is not normalised",
        mistake="b2 orthogonalised but not normalised",
    ),
    Mutant(
        id="6d-b2-not-orthogonalised",
        module=12,
        file=FILE,
        function="rotation_6d_to_matrix",
        find=_B2,
        replace="    b2 = F.normalize(a2, dim=-1)\n",
        phrase="b2 is not orthogonal to b1",
        mistake="b2 = a2 / |a2| without removing its component along b1",
    ),
    Mutant(
        id="6d-b3-reflected",
        module=12,
        file=FILE,
        function="rotation_6d_to_matrix",
        find="    b3 = torch.linalg.cross(b1, b2, dim=-1)\n",
        replace="    b3 = torch.linalg.cross(b2, b1, dim=-1)\n",
        phrase="b3 must be b1 x b2",
        mistake="b3 = b2 x b1: det(R) = -1",
    ),
    Mutant(
        id="undistort-divides",
        module=12,
        file=FILE,
        function="undistort_normalized",
        find="    return n * (1.0 + k[0] * r2 + k[1] * r2 * r2)\n",
        replace="    return n / (1.0 + k[0] * r2 + k[1] * r2 * r2)\n",
        phrase="it divides by the radial factor",
        mistake="the radial factor divided instead of multiplied (the distortion's direction)",
    ),
    Mutant(
        id="distort-one-division",
        module=12,
        file=FILE,
        function="distort_normalized",
        find="    return newton(s) * n_u\n",
        replace="    return n_u / (1.0 + a + b)\n",
        phrase="is only a first approximation of the inverse",
        mistake="the inverse distortion as a division by the factor at n_u, no solve",
    ),
    Mutant(
        id="distortion-in-pixels",
        module=12,
        file=FILE,
        function="forward",
        find=_UNDISTORT_IN_FORWARD,
        replace=(
            "        focal = torch.stack([K[0, 0], K[1, 1]])\n"
            "        n_u = undistort_normalized(torch.stack([x, y], dim=-1) * focal, "
            "self.distortion()) / focal\n"
        ),
        phrase="the distortion is applied in pixels",
        mistake="the radial distortion applied to u - cx, v - cy in pixels",
    ),
    Mutant(
        id="forward-distort-for-undistort",
        module=12,
        file=FILE,
        function="forward",
        find=_UNDISTORT_IN_FORWARD,
        replace=_UNDISTORT_IN_FORWARD.replace("undistort_normalized", "distort_normalized"),
        phrase="the rays are those of n_u = distort_normalized(n)",
        mistake="forward goes from the pixel to the ray with the inverse distortion",
    ),
    Mutant(
        id="project-undistort-for-distort",
        module=12,
        file=FILE,
        function="project",
        find="            n = distort_normalized(torch.stack([n_ux, n_uy], dim=-1), k)\n",
        replace="            n = undistort_normalized(torch.stack([n_ux, n_uy], dim=-1), k)\n",
        phrase="project's pixels are those of n = undistort_normalized(n_u)",
        mistake="project goes from the ray to the pixel with the forward distortion",
    ),
    Mutant(
        id="camera-y-not-flipped",
        module=12,
        file=FILE,
        function="forward",
        find=_D_CAM,
        replace=_D_CAM.replace("-n_u[:, 1]", "n_u[:, 1]"),
        phrase="OpenGL's +y is up",
        mistake=_Y_FLIPPED,
    ),
    Mutant(
        id="project-y-not-flipped",
        module=12,
        file=FILE,
        function="project",
        find="            n_uy = -(y_cam[:, 1] * scale - delta_d[:, 1])\n",
        replace="            n_uy = y_cam[:, 1] * scale - delta_d[:, 1]\n",
        phrase="OpenGL's +y is up",
        mistake=_Y_FLIPPED,
    ),
    Mutant(
        id="offsets-random-init",
        module=12,
        file=FILE,
        function="__init__",
        find="        self.ray_origin_offset = nn.Parameter(torch.zeros(3, G, G, dtype=dtype))\n",
        replace="        self.ray_origin_offset = nn.Parameter(0.01 * torch.randn(3, G, G))\n",
        phrase="every residual must start at zero",
        mistake="ray offsets initialised at random, not at zero",
    ),
    Mutant(
        id="rotation-residual-without-identity",
        module=12,
        file=FILE,
        function="c2w",
        find="rotation_6d_to_matrix(self.identity_6d + self.rotation_residual[idx])",
        replace="rotation_6d_to_matrix(self.rotation_residual[idx])",
        phrase="the residual is not added to the identity's 6D vector",
        mistake="the 6D residual used as the rotation itself, not added to the identity's",
    ),
]
