"""FMU slave sources: thin pythonfmu adapters over the model library."""
