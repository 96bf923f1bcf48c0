"""Ergonomic Touchpad drivers: Linux evdev (``touchpad.evdev``) and our serial pad protocol
(``touchpad.serial``). Codecs are sans-I/O (:mod:`.evdev`, :mod:`.serial`); :mod:`.driver` holds
the backends and their I/O threads."""
