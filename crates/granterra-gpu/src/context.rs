//! context (under construction).
