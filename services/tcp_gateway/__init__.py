"""tcp_gateway: the headset TCP protocol on one side, the bus on the other."""
