"""exoctrl: assist-as-needed exoskeleton control from nullspace policies learned from healthy gait.

Importing the library needs no MuJoCo; the simulation lives in the separate ``sim`` package.
"""

__version__ = "0.1.0"
