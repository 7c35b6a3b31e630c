"""PyBullet clients for the worlds: one DIRECT-mode client per environment, so envs share no state."""

import os
import sys


def _quiet_import():
    # PyBullet's C code prints its build time to stderr on import.
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 2)
            import pybullet
    finally:
        os.dup2(saved, 2)
        os.close(saved)
    return pybullet


p = _quiet_import()
from pybullet_utils.bullet_client import BulletClient  # noqa: E402


def direct_client() -> BulletClient:
    """
    :return: a new PyBullet client in DIRECT mode (no window), its connection banner silenced
    """
    # PyBullet's C code prints "argv[0]=" to the process's stdout on every connect.
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 1)
            client = BulletClient(connection_mode=p.DIRECT)
    finally:
        os.dup2(saved, 1)
        os.close(saved)
    return client
