"""render: Mitsuba 3 renders a scene into an image set with exact ground truth (issue 3)."""
