"""hazards: what each wearer is warned about, from tracks, headset poses and transforms (``core.py``)."""
