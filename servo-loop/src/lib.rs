//! The servo-loop launcher: the offline runner and the paper reproduction. The `servo-loop`
//! binary is thin glue over this.

pub mod launch;
pub mod paper;
pub mod sim;
