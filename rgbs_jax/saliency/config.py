"""Saliency settings shared by simulation, training, evaluation and the real-robot runtime.

One `SaliencyConfig` says how contacts become maps; `rgbs_jax.saliency.contacts.
saliency_from_contacts` applies it (the one function every consumer calls).
"""

from __future__ import annotations

import dataclasses
import math

from rgbs_jax.saliency.gaussian import MODES, SIGMA_MAX, SIGMA_MIN

# The paper's sigmas are in pixels of its 224 x 224 images. Stated here rather than imported from
# envs.robot.constants.IMAGE_SIZE (equal, checked by tests/saliency/test_saliency_config.py) because
# the real-robot runtime imports this module and ships without the simulator's `envs` package.
REFERENCE_IMAGE_SIZE = 224

# The force scale and the sigma rule, chosen so that a trunk can see the maps: gamma 1.5 lifts the
# typical map peak, and the paper's 4-12 px widths kept at every image size stay wider than the
# stem's stride-4 output grid at 64 px (`python -m rgbs_jax.bench.saliency_readout maps` measures
# both; the numbers: docs/findings.md#presets-and-constants-why-they-are-what-they-are). Runs stored before keep the values their config.json holds (gamma 1,
# scale_sigma_with_image true).
DEFAULT_GAMMA = 1.5
DEFAULT_SCALE_SIGMA_WITH_IMAGE = False


@dataclasses.dataclass(frozen=True)
class SaliencyConfig:
    """How contacts are rendered into saliency maps (paper Eq. 4, App. A.1).

    Attributes:
      mode: "force" (force-modulated RGB-S) or "binary" (Binary RGB-S ablation, Table 3).
      sigma_min, sigma_max: Gaussian widths (pixels at 224 x 224); sim default 4 / 12
        (force-dependent width); equal values give the constant width of the real robot.
      gamma: force scale in tanh(gamma f / f_limit); 1.5 (`DEFAULT_GAMMA`: a median map peak of
        0.5 on the simulator's contacts; it was 1 before session 20, a median peak of 0.35).
      f_limit: saturation force (N) of one rendered contact.
      scale_sigma_with_image: multiply the sigmas by image_size / 224 so that a smaller image
        (CPU presets) shows the same blobs relative to the scene. Default False: the sigmas are
        pixels at every image size (the paper's 4-12 px), so the stem sees them at 64 and 96 px
        (True, the default before session 20, gave 1.1-3.4 px at 64 px).
      shift: (dx, dy) integer pixel shift of the map (misalignment ablation, Table 4); (0, 0) off.
    """

    mode: str = "force"
    sigma_min: float = SIGMA_MIN
    sigma_max: float = SIGMA_MAX
    gamma: float = DEFAULT_GAMMA
    f_limit: float = 1.0
    scale_sigma_with_image: bool = DEFAULT_SCALE_SIGMA_WITH_IMAGE
    shift: tuple[int, int] = (0, 0)

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"SaliencyConfig.mode must be one of {MODES}, got {self.mode!r}")
        for name in ("sigma_min", "sigma_max", "gamma", "f_limit"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"SaliencyConfig.{name} must be a finite number > 0, got {v!r}")
        if self.sigma_max < self.sigma_min:
            raise ValueError(f"SaliencyConfig.sigma_max ({self.sigma_max!r}) must be >= sigma_min ({self.sigma_min!r})")
        shift = tuple(self.shift)
        if len(shift) != 2 or not all(isinstance(s, int) and not isinstance(s, bool) for s in shift):
            raise ValueError(f"SaliencyConfig.shift must be two ints (dx, dy), got {self.shift!r}")
        object.__setattr__(self, "shift", shift)

    def sigmas(self, image_size: int) -> tuple[float, float]:
        """(sigma_min, sigma_max) in pixels of an image of side `image_size`."""
        scale = image_size / REFERENCE_IMAGE_SIZE if self.scale_sigma_with_image else 1.0
        return self.sigma_min * scale, self.sigma_max * scale
