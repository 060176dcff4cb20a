"""Capturing sessions: ``run`` (a whole capture), ``flow`` (one view after another),
``background`` (processing while capturing), ``devices`` (real and virtual backends),
``sim`` (the virtual rig and its ground truth) and the session writer they share."""
