//! `aidnav-aiding`: the aiding process (also `aidnav service aiding`).

aidnav_service_common::service_binary!("aiding", aidnav_service_aiding, mission.common);
