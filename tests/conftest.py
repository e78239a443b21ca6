"""Suite-wide settings: one torch thread (reproducible and no oversubscription on 2 cores), Agg plots."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import torch  # noqa: E402

torch.set_num_threads(1)
