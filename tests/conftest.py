"""Suite-wide settings."""

import torch as th

# The tests' tensors are small (one sample at a time): torch's intra-op threads only add contention;
# on a 2-core machine running anything else they made a 10K-element dot 6 to 30 times slower.
th.set_num_threads(1)
