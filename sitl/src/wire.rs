//! transitional: removed after the house merge. The vehicle-link codec and the framer moved to
//! `qp_wire` (`qp_wire::codec`, `qp_wire::framing`, `qp_wire::Counters`); this module keeps the
//! old `qp_sitl::wire::*` paths alive for the other streams' branches until the integrator
//! rewrites them.

pub use qp_wire::codec::*;
pub use qp_wire::counters::Counters;
pub use qp_wire::framing::*;
