"""Range-only formation keeping after Cao and Morse (ECC 2007)."""

__version__ = '0.1.0'
