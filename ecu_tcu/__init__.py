"""Reference ECU and TCU controllers; each runs as its own CAN node.

Built by the controllers issue; the package exists so the distribution's layout is
fixed from the start.
"""
