"""mikes: onboard software of the Mikeš delivery robot (FMFI UK, pavilion I)."""

__version__ = "0.1.0"
