//! `aidnav-foxglove`: the Foxglove live view process (also `aidnav service foxglove`).

aidnav_service_common::service_binary!("foxglove", aidnav_service_foxglove);
