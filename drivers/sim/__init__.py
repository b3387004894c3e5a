"""The simulated robot for dry runs: the world (room, robot, devices, scripted events),
the sim drivers over it, the scenario files and the sim navigator.

This file imports nothing: each module is imported by name (``drivers.sim.world``, ...).
"""
