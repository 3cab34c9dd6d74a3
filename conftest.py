"""pytest set-up shared by tests/ and the doctests in iql_torch/.

One thread: two OpenMP threads on two shared cores can stall badly.
"""

import torch

torch.set_num_threads(1)
