"""The contract between the backend and the UW3 controller (or its emulator).

`uw3.dbc` (every CAN frame) and `uw3.urdf` (the arm) are the single sources of truth;
this package reads them and adds what both sides need to speak over CAN: the E2E
protection, a strict typed codec, the bus factory and the rig configuration loader.
"""

from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
DBC_PATH = PACKAGE_DIR / "uw3.dbc"
URDF_PATH = PACKAGE_DIR / "uw3.urdf"
DEFAULT_CONFIG_PATH = PACKAGE_DIR / "rig.toml"
