"""Camera model, projection and force-modulated Gaussian saliency rendering (paper Sec. 3.2).

Modules: `camera` (K, R, t and their conventions), `projection` (points -> pixels), `gaussian`
(the renderer: per-contact amplitude and width, chunked separable Gaussians, the dense reference),
`config` (`SaliencyConfig`), `contacts` (`saliency_from_contacts`, what every consumer calls),
`variants` (the RGB overlay and the pixel shift of the ablations).
"""

from rgbs_jax.saliency.camera import (
    CameraParams,
    centre_crop_box,
    crop_resize_intrinsics,
    intrinsics_from_fovy,
    intrinsics_matrix,
    make_camera_params,
    mujoco_camera_params,
    opencv_extrinsics_from_mujoco,
    realsense_intrinsics,
    stack_cameras,
)
from rgbs_jax.saliency.config import SaliencyConfig
from rgbs_jax.saliency.contacts import saliency_from_contacts
from rgbs_jax.saliency.gaussian import (
    RENDERERS,
    contact_amplitude_sigma,
    default_contacts_per_step,
    default_renderer,
    render_saliency,
    render_saliency_dense,
    render_saliency_views,
)
from rgbs_jax.saliency.projection import project_points, project_points_camera
from rgbs_jax.saliency.variants import render_rgb_overlay, shift_saliency

__all__ = [
    "RENDERERS",
    "CameraParams",
    "SaliencyConfig",
    "centre_crop_box",
    "contact_amplitude_sigma",
    "crop_resize_intrinsics",
    "default_contacts_per_step",
    "default_renderer",
    "intrinsics_from_fovy",
    "intrinsics_matrix",
    "make_camera_params",
    "mujoco_camera_params",
    "opencv_extrinsics_from_mujoco",
    "project_points",
    "project_points_camera",
    "realsense_intrinsics",
    "render_rgb_overlay",
    "render_saliency",
    "render_saliency_dense",
    "render_saliency_views",
    "saliency_from_contacts",
    "shift_saliency",
    "stack_cameras",
]
