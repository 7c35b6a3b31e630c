"""
The paper's experiment in simulation: the same as ``sb3-selfreflect paper`` (its flags: ``--help``).

    python scripts/reproduce_paper.py --seed 0 --out runs/paper --json runs/paper/seed_0.json
"""

import sys

from sb3_selfreflect.experiments.paper import main

if __name__ == "__main__":
    main(sys.argv[1:])
