"""The CAN side: the DBC as the wire contract, E2E protection, fault injection, the bus nodes.

- ``hopper.dbc``: the message set (``pulsectl dbc`` prints it);
- :mod:`~pulsectl.canbus.codec`: the one module that speaks cantools;
- :mod:`~pulsectl.canbus.e2e`: CRC-8 SAE J1850 and the alive counter;
- :mod:`~pulsectl.canbus.faults`: what a node may be told to do wrong;
- :mod:`~pulsectl.canbus.nodes`: the plant (drive and sensors) and the controller as bus nodes;
- :mod:`~pulsectl.canbus.realtime`: the nodes against the wall clock;
- :mod:`~pulsectl.canbus.profiles`: the bus profiles (dbc, cia402) behind one registry;
- :mod:`~pulsectl.canbus.decoding`: the DBC profile's log decoder;
- :mod:`~pulsectl.canbus.options`: python-can's bus flags for the commands;
- :mod:`~pulsectl.canbus.bus`: the one module that opens python-can buses;
- :mod:`~pulsectl.canbus.simbus`: the in-process bus of the simulated-time loops;
- :mod:`~pulsectl.canbus.logs`: CAN log files, written and read.
"""
