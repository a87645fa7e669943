"""`python -m rgbs_jax.train`: collect (if needed), train, evaluate and export one experiment.

The entry point of the `rgbs_jax.training` package (its docstring maps the modules; the CLI is
`rgbs_jax.training.cli`). The names below stay importable from here for the callers of the
former single module (`from rgbs_jax import train as T`; `T.train`, `T.train_seeds`,
`T.load_data`, ...).
"""

import sys

from rgbs_jax.training import *  # noqa: F401,F403  (the package's public names)
from rgbs_jax.training import __all__  # noqa: F401
from rgbs_jax.training.cli import main
from rgbs_jax.training.data import device_dataset as _device_dataset  # noqa: F401  (tests)
from rgbs_jax.training.step import build as _build  # noqa: F401  (tests, rgbs_jax.bench.train)

if __name__ == "__main__":
    sys.exit(main())
