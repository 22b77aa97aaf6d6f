"""Demonstrations from RGB-D video: a recorded rig (`rig`), the recorder (`recorder`), and the extraction
of single-object moves from the files alone (`tracking`, `periods`, `rigid`, `extract`)."""
