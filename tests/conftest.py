import os

import pytest
import torch

# 2-core CI machine: one torch thread per process keeps the cores from being oversubscribed.
torch.set_num_threads(1)
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("RAY_DEDUP_LOGS", "0")


@pytest.fixture
def minatar_settings():
    from byot_ray.config import MinAtarSettings
    return MinAtarSettings()
