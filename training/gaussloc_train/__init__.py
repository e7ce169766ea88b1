"""Training package for gaussloc: MA-Net heatmap regression of a Gaussian
implicit occupancy function (Gaudillière et al., IROS 2023)."""

__version__ = "0.1.0"
