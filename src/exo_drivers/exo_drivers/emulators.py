"""Device emulators for tests and the simulation (one import for both kinds).

* :class:`NetFTEmulator`: an ATI Net F/T box speaking RDT on 127.0.0.1.
* :class:`EmulatedDrive`, :class:`EmulatedDriveBus`: CiA 402 drives on
  canopen ``LocalNode``s with the shipped EDS.
"""

from .cia402_emulator import EmulatedDrive, EmulatedDriveBus
from .netft_emulator import NetFTEmulator

__all__ = ["EmulatedDrive", "EmulatedDriveBus", "NetFTEmulator"]
