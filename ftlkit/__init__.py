"""ftlkit: Fractional Transfer Learning for Dreamer, reproducible."""
