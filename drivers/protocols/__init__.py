"""Protocol drivers: the wire protocols of the real devices (CANSimple on ODrive, RoboteQ,
Numato, LCUS relays) and the serial port they share.

``odrive.py`` is over 600 lines: the CAN link (``CanLink``), the drive and the battery
over it; moved here unchanged while its settings reading is being rewritten, it is the
next to split (the link into a module of its own).
"""
