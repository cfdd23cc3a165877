"""tactar: visual-tactile teleoperation (TactAR) and slow-fast policy learning (RDP).

Conventions used everywhere (see docs/conventions.md): SI units, robot world frame z-up,
quaternions w,x,y,z in Python, time as int64 nanoseconds, poses named ``T_<to>_<from>``.
"""

__version__ = "0.1.0"
