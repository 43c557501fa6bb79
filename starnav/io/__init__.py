"""Files: PNG, deflate, EXR decoding and atomic writes."""
