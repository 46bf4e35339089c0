"""One seeding helper for every source of randomness (random, numpy, torch)."""
import random

import numpy as np


def set_seed(seed: int) -> np.random.Generator:
    """Seed python, numpy and torch (if imported lazily) and return a fresh numpy Generator."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    try:
        import torch
    except ImportError:  # torch is optional for the simulator-only parts
        pass
    else:
        torch.manual_seed(seed)
    return np.random.default_rng(seed)
