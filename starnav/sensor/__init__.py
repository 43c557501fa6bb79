"""The sensor model: photometry, noise, optics and detector, and its glue to the generator."""
