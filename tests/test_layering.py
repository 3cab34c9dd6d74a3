"""The functional core and the fused trainer import torch alone; TorchRL stays in the shell."""

import subprocess
import sys


def test_core_and_fused_trainer_do_not_import_torchrl_or_tensordict():
    code = (
        "import sys\n"
        "import iql_torch.core.rng, iql_torch.core.grid, iql_torch.core.explore, iql_torch.core.td\n"
        "import iql_torch.core.backtrack, iql_torch.core.tracking\n"
        "import iql_torch.learn, iql_torch.world, iql_torch.train\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('torchrl', 'tensordict'))\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"torch-only modules pulled in: {out.stdout.strip()}"


def test_the_shell_does_use_torchrl():
    code = "import sys, iql_torch.rl; print('torchrl' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "True"
