//! (ESC side: to be written)
