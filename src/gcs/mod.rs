//! The GCS link: quadpilot as the vehicle a ground control station sees (DESIGN §3).

pub mod mission_service;
