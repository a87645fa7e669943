"""rgbs_jax: image-aligned tactile saliency (RGB-S) for dexterous manipulation, in JAX."""

__version__ = "0.1.0"
