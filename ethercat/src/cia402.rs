//! (drive side: to be written)
