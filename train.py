"""Train from a YAML config: ``python train.py configs/gridworld_maxent.yaml [--set k=v]``.

The same as the console script ``torch-irl train``; see docs/quickstart.md.
"""

import sys

from torch_irl.experiment import train_main

if __name__ == "__main__":
    sys.exit(train_main())
