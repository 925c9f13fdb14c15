"""The physical components of the EHPV steering circuit, one per module."""
