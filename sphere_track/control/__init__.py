"""Bottom controllers (50 Hz): HSMC for velocity, HTSMC for roll/direction (paper eq. 4)."""

from sphere_track.control.bottom import BottomControllers, make_bottom_controllers
from sphere_track.control.hsmc import HSMC, HSMCGains
from sphere_track.control.htsmc import HTSMC, HTSMCGains

__all__ = ["HSMC", "HSMCGains", "HTSMC", "HTSMCGains", "BottomControllers", "make_bottom_controllers"]
