"""Assist-as-needed nullspace controller: online phase estimation, the correction QP per tick, baselines,
safety, and a soft real-time loop. Importing it needs neither MuJoCo nor Pinocchio."""
