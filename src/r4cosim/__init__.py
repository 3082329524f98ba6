"""r4cosim: co-simulation of the R4 parallel robot and the paper's dual-space controllers."""

__version__ = "0.1.0"
