//! `aidnav-simulator`: the simulator process (also `aidnav service simulator`).

aidnav_service_common::service_binary!("simulator", aidnav_service_simulator);
