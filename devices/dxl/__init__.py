"""Dynamixel XM430 servos over Protocol 2.0: control table and units (control_table), packet
framing (protocol), the bus driver on dynamixel-sdk (bus) and a byte-level emulator (emulator)."""
