"""ODrive over CAN (CANSimple): protocol frames and driver."""
