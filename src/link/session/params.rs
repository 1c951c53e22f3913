//! Reading the one parameter the mission judges before arming, the vehicle's
//! GCS-loss failsafe: PARAM_REQUEST_READ, asked again until its PARAM_VALUE
//! comes, a few times at most.

/// Asked again this often until answered, seconds.
const RETRY_S: f64 = 2.0;
/// At most this many asks.
const ATTEMPTS: u32 = 5;

/// One parameter as the vehicle reported it.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ParamValue {
    /// Its name.
    pub name: &'static str,
    /// Its value (PARAM_VALUE carries every type as a float).
    pub value: f32,
}

/// Where reading one parameter stands.
#[derive(Debug, Clone, Default)]
pub(super) struct ParamRead {
    name: Option<&'static str>,
    asked: u32,
    last_s: f64,
    value: Option<f32>,
}

impl ParamRead {
    /// Begins reading `name` (again, after a reboot).
    pub(super) fn start(&mut self, name: &'static str) {
        *self = Self { name: Some(name), ..Self::default() };
    }

    /// The name to ask for now, if an ask is due at `now_s`.
    pub(super) fn due(&self, now_s: f64) -> Option<&'static str> {
        self.due_at().filter(|t| *t <= now_s).and(self.name)
    }

    /// When the next ask is due (`None`: answered, or given up).
    pub(super) fn due_at(&self) -> Option<f64> {
        self.name?;
        let next = if self.asked == 0 { f64::NEG_INFINITY } else { self.last_s + RETRY_S };
        (self.value.is_none() && self.asked < ATTEMPTS).then_some(next)
    }

    /// An ask went out at `now_s`.
    pub(super) fn asked(&mut self, now_s: f64) {
        self.asked += 1;
        self.last_s = now_s;
    }

    /// A PARAM_VALUE arrived; taken when it is ours.
    pub(super) fn received(&mut self, name: &str, value: f32) {
        if self.name == Some(name) {
            self.value = Some(value);
        }
    }

    /// The value, once read.
    pub(super) fn value(&self) -> Option<ParamValue> {
        Some(ParamValue { name: self.name?, value: self.value? })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn asked_at_once_then_every_retry_until_answered_or_five_asks() {
        let mut p = ParamRead::default();
        assert_eq!(p.due(0.0), None, "nothing to read yet");
        p.start("FS_GCS_ENABLE");
        assert_eq!(p.due(0.0), Some("FS_GCS_ENABLE"));
        p.asked(0.0);
        assert_eq!((p.due(1.9), p.due_at()), (None, Some(2.0)));
        for k in 1..5 {
            assert!(p.due(f64::from(k) * 2.0).is_some());
            p.asked(f64::from(k) * 2.0);
        }
        assert_eq!(p.due_at(), None, "given up after five asks");
        p.received("SYSID_THISMAV", 3.0);
        assert_eq!(p.value(), None, "not ours");
        p.received("FS_GCS_ENABLE", 1.0);
        assert_eq!(p.value(), Some(ParamValue { name: "FS_GCS_ENABLE", value: 1.0 }));
    }
}
