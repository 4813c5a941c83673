"""What one ctoprl process owns, whichever command or worker it is: its stop signals, its
progress display, and its device and precision policy."""
