"""``python -m mhekf_jax`` runs the ``mhekf`` command (`mhekf_jax.cli.main`)."""

import sys

from mhekf_jax.cli.main import main

sys.exit(main())
