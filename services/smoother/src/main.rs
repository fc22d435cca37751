//! `aidnav-smoother`: the smoother process (also `aidnav service smoother`).

aidnav_service_common::service_binary!("smoother", aidnav_service_smoother, mission.common);
