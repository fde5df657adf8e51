//! The wire messages the store keeps on disk: a calibration record is the proto3 JSON of its
//! `CalibrateResponse`, a workpiece's metadata the proto3 JSON of its `Workpiece`. The store
//! knows them only through [`CalibrationRecord`] and [`WorkpieceMeta`].

use std::time::{Duration, SystemTime};

use grindvis_io::store::{CalibrationRecord, WorkpieceMeta};

use crate::proto;

/// The current time as a wire `Timestamp`.
pub fn now() -> pbjson_types::Timestamp {
    timestamp(SystemTime::now())
}

/// A `SystemTime` as a wire `Timestamp` (times before 1970 become 1970).
pub fn timestamp(t: SystemTime) -> pbjson_types::Timestamp {
    let d = t.duration_since(SystemTime::UNIX_EPOCH).unwrap_or_default();
    pbjson_types::Timestamp { seconds: d.as_secs() as i64, nanos: d.subsec_nanos() as i32 }
}

/// A wire `Timestamp` as a `SystemTime` (negative or missing: 1970).
pub fn system_time(t: Option<&pbjson_types::Timestamp>) -> SystemTime {
    let (s, n) = t.map_or((0, 0), |t| (t.seconds.max(0) as u64, t.nanos.clamp(0, 999_999_999) as u32));
    SystemTime::UNIX_EPOCH + Duration::new(s, n)
}

impl CalibrationRecord for proto::CalibrateResponse {
    fn id(&self) -> &str {
        self.calibration.as_ref().map_or("", |c| c.id.as_str())
    }

    fn assign(&mut self, id: &str, created: SystemTime, note: &str) {
        let cal = self.calibration.get_or_insert_with(Default::default);
        cal.id = id.to_string();
        cal.created = Some(timestamp(created));
        cal.note = note.to_string();
    }

    fn set_active(&mut self, active: bool) {
        if let Some(c) = self.calibration.as_mut() {
            c.active = active;
        }
    }

    fn check(&self) -> Result<(), String> {
        let cal = self.calibration.as_ref().ok_or("record has no calibration")?;
        if cal.scanner_to_mount.len() != 16 {
            return Err("record's scannerToMount is not 16 numbers".into());
        }
        Ok(())
    }
}

impl WorkpieceMeta for proto::Workpiece {
    fn id(&self) -> &str {
        &self.id
    }

    fn created(&self) -> SystemTime {
        system_time(self.created.as_ref())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timestamps_round_trip_and_records_are_checked() {
        let t = SystemTime::UNIX_EPOCH + Duration::new(1_797_184_512, 123_456_789);
        assert_eq!(system_time(Some(&timestamp(t))), t);
        assert_eq!(system_time(None), SystemTime::UNIX_EPOCH);
        let mut rec = proto::CalibrateResponse::default();
        assert_eq!(rec.check().unwrap_err(), "record has no calibration");
        rec.assign("cal-1", t, "n");
        assert_eq!(CalibrationRecord::id(&rec), "cal-1");
        assert!(rec.check().unwrap_err().contains("16"));
        rec.calibration.as_mut().unwrap().scanner_to_mount = vec![0.0; 16];
        rec.set_active(true);
        assert!(rec.check().is_ok() && rec.calibration.unwrap().active);
    }
}
