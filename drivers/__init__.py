"""Drivers: drive base, lamp, safety inputs, battery, beacon; serial, CAN and simulated.

This package knows nothing of behaviour trees, planning or the app.
"""
