"""Everything between the plant and a CAN bus, and the ``amt-hil`` command line."""
