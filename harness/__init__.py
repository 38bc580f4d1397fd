"""flexarm harness: build the FMUs, co-simulate them, check and report."""
__version__ = "0.1.0"
