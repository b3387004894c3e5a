"""Protocol drivers: the wire protocols of the real devices (CANSimple on ODrive, RoboteQ,
Numato, LCUS relays) and the serial port they share."""
