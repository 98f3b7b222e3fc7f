//! scene (under construction).
