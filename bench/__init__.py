"""The FMI test bench for the Sohl & Bobrow hydraulic servo (run: python -m bench)."""
__version__ = "0.1.0"
