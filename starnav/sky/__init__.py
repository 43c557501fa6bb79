"""The sky: stars from the catalogue, the ephemeris, and the solar-system bodies' physics."""
