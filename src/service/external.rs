//! The answer to our MAV_CMD_EXTERNAL_WIND_ESTIMATE, followed per command:
//! PX4 answers twice (ACCEPTED from EKF2, UNSUPPORTED from Commander), so a
//! refusal is only a refusal when no ACCEPTED came within [`WAIT_US`], or
//! by the time the next command goes out.

/// How long a command waits for its answers, us.
pub const WAIT_US: u64 = 1_000_000;

/// The command last sent and what it got.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Pending {
    sent: Option<(u64, bool, Vec<u8>)>,
}

impl Pending {
    /// A COMMAND_ACK for it (`result` a MAV_RESULT).
    pub fn on_ack(&mut self, result: u8) {
        if let Some(p) = self.sent.as_mut() {
            if result == 0 {
                p.1 = true;
            } else {
                p.2.push(result);
            }
        }
    }

    /// At `now`: the refusals, once the wait is over with no ACCEPTED.
    pub fn settle(&mut self, now: u64) -> Option<Vec<u8>> {
        let (sent, accepted, negatives) = self.sent.take()?;
        if accepted {
            return None;
        }
        if now.saturating_sub(sent) < WAIT_US {
            self.sent = Some((sent, accepted, negatives));
            return None;
        }
        (!negatives.is_empty()).then_some(negatives)
    }

    /// A new command sent at `now`: the refusals the one before got, when
    /// it is still waiting with no ACCEPTED (they are not lost unsaid).
    pub fn sent(&mut self, now: u64) -> Option<Vec<u8>> {
        let before = self.sent.replace((now, false, vec![]));
        match before {
            Some((_, false, negatives)) if !negatives.is_empty() => Some(negatives),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_refusal_is_said_after_the_wait_or_when_the_next_goes_out() {
        let mut p = Pending::default();
        // PX4: UNSUPPORTED, then ACCEPTED within the wait: no refusal.
        assert_eq!(p.sent(0), None);
        p.on_ack(3);
        p.on_ack(0);
        assert_eq!(p.settle(1_500_000), None);
        // Refused, the wait over: said.
        assert_eq!(p.sent(2_000_000), None);
        p.on_ack(3);
        assert_eq!(p.settle(2_500_000), None);
        assert_eq!(p.settle(3_000_000), Some(vec![3]));
        // At 2 Hz the next goes out before the wait is over: the refusal
        // is said then (it was overwritten unsaid).
        assert_eq!(p.sent(4_000_000), None);
        p.on_ack(4);
        assert_eq!(p.settle(4_400_000), None);
        assert_eq!(p.sent(4_500_000), Some(vec![4]));
        // No answer at all: nothing to say.
        assert_eq!(p.settle(6_000_000), None);
    }
}
