"""Helpers every vinebench package may use (``sim``, ``perception``, ``pruning``, ``control``,
``vinebench``); it imports none of them. :mod:`vbcommon.files`: atomic file writes, user files read with one-line errors."""
