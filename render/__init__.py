"""render: scene -> pixels and truth (the analytic renderer, the Mitsuba 3 star and frame sensors, tiles, detector, FITS)."""
