//! granular (under construction).
