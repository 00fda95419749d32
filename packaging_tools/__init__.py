"""Build-time helpers (extension packaging); not part of the add-on."""
