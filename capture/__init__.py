"""Capture backends (the real device, the virtual rig) and the session writer they share."""
