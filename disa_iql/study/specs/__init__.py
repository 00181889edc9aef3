"""The built-in studies, one module each (importing it registers the study)."""
