"""What a sample is allowed to be, whichever door it comes through."""
