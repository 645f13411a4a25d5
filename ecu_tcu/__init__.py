"""Reference ECU and TCU controllers, each its own CAN node, and their ``amt-hil``
commands (``ecu_tcu/commands``, registered as entry points).

Uses hil (bus, codec, E2E, clock, the plant server for lockstep runs) and the
plant's public API; hil never imports this package.
"""
