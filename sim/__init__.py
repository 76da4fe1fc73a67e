"""MuJoCo closed-loop simulation of a patient walking on a treadmill in the exoskeleton."""
