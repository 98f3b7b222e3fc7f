//! clipmap (under construction).
