//! `aidnav-strapdown`: the strapdown process (also `aidnav service strapdown`).

aidnav_service_common::service_binary!("strapdown", aidnav_service_strapdown);
