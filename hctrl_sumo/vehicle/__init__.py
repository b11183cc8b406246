"""vehicle stage."""
