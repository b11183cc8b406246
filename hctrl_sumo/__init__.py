"""hctrl-sumo: safe hierarchical behaviour planning (H-CtRL) in recorded traffic, on SUMO."""

__version__ = "0.1.0"
