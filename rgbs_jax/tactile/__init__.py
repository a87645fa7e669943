"""Tactile simulation (paper App. A.1): hand-surface sample points, object SDFs, contact band,
spring-damper normal forces with regularised friction, and 44-node readings. Pure JAX at run time;
set-up (sampling, reading geoms) in NumPy from a ``mujoco.MjModel``."""

from rgbs_jax.tactile.contact import (
    DenseContacts,
    TactileConfig,
    compute_contacts,
    nearest_object,
    node_readings,
    simulate_tactile,
    simulate_tactile_from_data,
)
from rgbs_jax.tactile.sample_points import (
    NodeSites,
    SurfaceSamples,
    assign_nodes,
    build_surface_samples,
    geom_surface_points,
    node_surface_normals,
    normals_to_world,
    point_velocity,
    samples_to_world,
    samples_velocity,
    tactile_node_sites,
)
from rgbs_jax.tactile.sdf import (
    Primitive,
    Shape,
    make_primitive,
    object_sdf,
    primitive_sdf,
    sdf_box,
    sdf_capsule,
    sdf_cylinder,
    sdf_plane,
    sdf_sphere,
    shape_from_mujoco_geoms,
    shape_sdf,
    union_of_boxes,
)
