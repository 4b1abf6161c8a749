"""Model tests run single-threaded: 2 OpenMP threads on 2 shared CPU cores spin-wait and crawl."""

import os

import torch

os.environ.setdefault("HF_HUB_OFFLINE", "1")
torch.set_num_threads(1)
