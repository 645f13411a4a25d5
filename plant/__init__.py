"""Physics of the AMT powertrain plant: no CAN, no I/O, no wall clock.

Units inside are SI (rad/s, N*m, Pa, m, s, kg*m^2); rpm, %, degrees exist only in
parameter files and at the CLI/CAN boundary, converted in :mod:`plant.units`.
"""
