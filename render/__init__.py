"""render: scene -> pixels and truth (analytic renderer; Mitsuba arrives with issue 3)."""
