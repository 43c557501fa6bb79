"""The probe: poses (position, attitude, velocity, epoch) drawn per sample."""
