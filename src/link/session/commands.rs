//! The COMMAND_LONG queue: ids, one command of a MAV_CMD in flight, retries, acks and refusals.

use std::collections::VecDeque;

use mavlink::dialects::ardupilotmega::{MavCmd, MavResult};

use super::timer::{earliest, first_time};
use super::SessionConfig;

/// Identifies one command sent with [`super::Session::command_long`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
pub struct CommandId(pub u64);

/// How a command ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum CommandOutcome {
    /// COMMAND_ACK MAV_RESULT_ACCEPTED.
    Accepted,
    /// COMMAND_ACK with another result (the raw MAV_RESULT value: 1
    /// temporarily rejected, 2 denied, 3 unsupported, 4 failed, ...).
    Refused(u8),
    /// No ack after every attempt.
    TimedOut,
    /// Replaced by a newer command with the same id, or the link was lost.
    Cancelled,
}

/// Who asked for a command, which decides what its end means.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum CmdPurpose {
    /// The caller, through `command_long`.
    User,
    /// SET_MESSAGE_INTERVAL of the configuration.
    Interval,
    /// REQUEST_MESSAGE GPS_GLOBAL_ORIGIN.
    OriginRequest,
    /// A step of an operation (mode, arm, takeoff, disarm).
    Op,
}

/// One command sent (or waiting to be).
#[derive(Debug, Clone)]
pub(super) struct Pending {
    pub(super) id: CommandId,
    pub(super) cmd: MavCmd,
    pub(super) params: [f32; 7],
    pub(super) attempts: u32,
    pub(super) sent_s: f64,
    pub(super) purpose: CmdPurpose,
    /// Refused: result and when; waits `refusal_reason_grace_s` for STATUSTEXT.
    pub(super) refused: Option<(u8, f64)>,
    pub(super) reasons: Vec<String>,
}

/// What a command in flight needs at `now`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Due {
    /// Nothing yet.
    Wait,
    /// Send it again.
    Retry,
    /// It is over: take it out and finish it so.
    Finish(CommandOutcome),
}

/// What an ack did to the queue.
#[derive(Debug)]
pub(super) enum Acked {
    /// No command in flight of that id (a late or foreign ack).
    Unmatched,
    /// IN_PROGRESS: still working, its retry clock restarted.
    InProgress,
    /// Refused: held for its STATUSTEXT reason.
    Held,
    /// Accepted: taken out, to be finished.
    Accepted(Pending),
}

/// The commands in flight and those waiting for one of their MAV_CMD to end.
#[derive(Debug)]
pub(super) struct CommandQueue {
    next_id: u64,
    pub(super) pending: Vec<Pending>,
    /// Commands waiting for an earlier command of the same id to finish.
    /// COMMAND_ACK names only the command, so two of one id in flight (the
    /// two SET_MESSAGE_INTERVAL requests) cannot be told apart: an ack for
    /// the second would settle the first, which may have been lost.
    deferred: VecDeque<Pending>,
}

impl CommandQueue {
    /// An empty queue; the first id is 1.
    pub(super) fn new() -> Self {
        Self { next_id: 1, pending: Vec::new(), deferred: VecDeque::new() }
    }

    /// A new command, not yet sent.
    pub(super) fn create(
        &mut self,
        now_s: f64,
        cmd: MavCmd,
        params: [f32; 7],
        purpose: CmdPurpose,
    ) -> Pending {
        let id = CommandId(self.next_id);
        self.next_id += 1;
        Pending { id, cmd, params, attempts: 0, sent_s: now_s, purpose, refused: None, reasons: Vec::new() }
    }

    /// Takes out the operation command of id `cmd` in flight, which a new one replaces.
    pub(super) fn take_op_in_flight(&mut self, cmd: MavCmd) -> Option<Pending> {
        let i = self.pending.iter().position(|p| p.cmd == cmd && p.purpose == CmdPurpose::Op)?;
        Some(self.pending.remove(i))
    }

    /// Takes out the waiting operation command of id `cmd`, which a new one replaces.
    pub(super) fn take_op_deferred(&mut self, cmd: MavCmd) -> Option<Pending> {
        let i = self.deferred.iter().position(|p| p.cmd == cmd && p.purpose == CmdPurpose::Op)?;
        self.deferred.remove(i)
    }

    /// Whether a command of id `cmd` is in flight.
    pub(super) fn in_flight(&self, cmd: MavCmd) -> bool {
        self.pending.iter().any(|q| q.cmd == cmd)
    }

    /// Whether a command of that purpose is in flight.
    pub(super) fn in_flight_for(&self, purpose: CmdPurpose) -> bool {
        self.pending.iter().any(|q| q.purpose == purpose)
    }

    /// Puts a command behind the one of its id in flight.
    pub(super) fn defer(&mut self, p: Pending) {
        self.deferred.push_back(p);
    }

    /// Records a command as sent (its first attempt) at `now_s`.
    pub(super) fn started(&mut self, mut p: Pending, now_s: f64) {
        p.sent_s = now_s;
        p.attempts = 1;
        self.pending.push(p);
    }

    /// The next waiting command of id `cmd`, once none of that id is in flight.
    pub(super) fn take_releasable(&mut self, cmd: MavCmd) -> Option<Pending> {
        if self.in_flight(cmd) {
            return None;
        }
        let i = self.deferred.iter().position(|q| q.cmd == cmd)?;
        self.deferred.remove(i)
    }

    /// A COMMAND_ACK: matches the oldest command of that id not already refused.
    pub(super) fn ack(&mut self, now_s: f64, command: u32, result: u8) -> Acked {
        let Some(i) = self.pending.iter().position(|p| p.cmd as u32 == command && p.refused.is_none()) else {
            return Acked::Unmatched;
        };
        if result == MavResult::MAV_RESULT_IN_PROGRESS as u8 {
            self.pending[i].sent_s = now_s; // still working: restart the retry clock
            return Acked::InProgress;
        }
        if result == MavResult::MAV_RESULT_ACCEPTED as u8 {
            return Acked::Accepted(self.pending.remove(i));
        }
        // Hold the refusal briefly: the STATUSTEXT saying why follows the ack.
        self.pending[i].reasons.clear();
        self.pending[i].refused = Some((result, now_s));
        Acked::Held
    }

    /// A warning STATUSTEXT: the reason of every refusal held.
    pub(super) fn note_reason(&mut self, text: &str) {
        for p in self.pending.iter_mut().filter(|p| p.refused.is_some()) {
            p.reasons.push(text.to_string());
        }
    }

    /// Takes out the DO_SET_MODE in flight (not refused): HEARTBEAT confirmed
    /// the mode even if its ack was lost.
    pub(super) fn take_mode_confirmed(&mut self) -> Option<Pending> {
        let i =
            self.pending.iter().position(|p| p.cmd == MavCmd::MAV_CMD_DO_SET_MODE && p.refused.is_none())?;
        Some(self.pending.remove(i))
    }

    /// What the command in flight at index `i` needs at `now_s` (`None`: no such index).
    pub(super) fn due(&self, i: usize, now_s: f64, cfg: &SessionConfig, lost: bool) -> Option<Due> {
        let p = self.pending.get(i)?;
        Some(if let Some((result, at)) = p.refused {
            if now_s - at >= cfg.refusal_reason_grace_s {
                Due::Finish(CommandOutcome::Refused(result))
            } else {
                Due::Wait
            }
        } else if now_s - p.sent_s >= cfg.command_retry_s {
            if lost {
                Due::Finish(CommandOutcome::Cancelled)
            } else if p.attempts >= cfg.command_attempts {
                Due::Finish(CommandOutcome::TimedOut)
            } else {
                Due::Retry
            }
        } else {
            Due::Wait
        })
    }

    /// Marks the command at index `i` sent again at `now_s`.
    pub(super) fn retried(&mut self, i: usize, now_s: f64) {
        if let Some(p) = self.pending.get_mut(i) {
            p.attempts += 1;
            p.sent_s = now_s;
        }
    }

    /// Takes out the command in flight at index `i`.
    pub(super) fn remove(&mut self, i: usize) -> Pending {
        self.pending.remove(i)
    }

    /// When a command in flight next needs [`Self::due`]: a retry (or the
    /// end of its attempts), or the end of a refusal's grace. Waiting
    /// commands have no timer: they start when the one ahead ends.
    pub(super) fn poll_timeout(&self, cfg: &SessionConfig) -> Option<f64> {
        earliest(self.pending.iter().map(|p| match p.refused {
            Some((_, at)) => first_time(at, cfg.refusal_reason_grace_s, false),
            None => first_time(p.sent_s, cfg.command_retry_s, false),
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ARM: MavCmd = MavCmd::MAV_CMD_COMPONENT_ARM_DISARM;

    fn queue_with(cmd: MavCmd, purpose: CmdPurpose, now_s: f64) -> CommandQueue {
        let mut q = CommandQueue::new();
        let p = q.create(now_s, cmd, [0.0; 7], purpose);
        q.started(p, now_s);
        q
    }

    #[test]
    fn retries_every_period_then_times_out() {
        let cfg = SessionConfig::new(1);
        let mut q = queue_with(ARM, CmdPurpose::Op, 0.0);
        assert_eq!(q.poll_timeout(&cfg), Some(1.0));
        let mut t = 0.0;
        for attempt in 1..cfg.command_attempts {
            assert_eq!(q.due(0, t + 0.999, &cfg, false), Some(Due::Wait), "attempt {attempt}");
            t = q.poll_timeout(&cfg).expect("in flight");
            assert_eq!(q.due(0, t, &cfg, false), Some(Due::Retry));
            q.retried(0, t);
        }
        let t = q.poll_timeout(&cfg).expect("in flight");
        assert_eq!(q.due(0, t, &cfg, false), Some(Due::Finish(CommandOutcome::TimedOut)));
        assert_eq!(q.due(1, t, &cfg, false), None);
    }

    #[test]
    fn a_lost_link_cancels_at_the_retry_time() {
        let cfg = SessionConfig::new(1);
        let q = queue_with(ARM, CmdPurpose::Op, 2.0);
        assert_eq!(q.due(0, 2.5, &cfg, true), Some(Due::Wait));
        assert_eq!(q.due(0, 3.0, &cfg, true), Some(Due::Finish(CommandOutcome::Cancelled)));
    }

    #[test]
    fn a_refusal_waits_its_grace_for_the_reason() {
        let cfg = SessionConfig::new(1);
        let mut q = queue_with(ARM, CmdPurpose::Op, 0.0);
        assert!(matches!(q.ack(0.3, ARM as u32, MavResult::MAV_RESULT_DENIED as u8), Acked::Held));
        q.note_reason("PreArm: GPS");
        let t = q.poll_timeout(&cfg).expect("held");
        assert_eq!(t, first_time(0.3, cfg.refusal_reason_grace_s, false).expect("finite"));
        assert_eq!(q.due(0, t - 1e-6, &cfg, false), Some(Due::Wait));
        assert_eq!(q.due(0, t, &cfg, false), Some(Due::Finish(CommandOutcome::Refused(2))));
        assert_eq!(q.pending[0].reasons, vec!["PreArm: GPS".to_string()]);
        // A second ack has nothing left to match.
        assert!(matches!(q.ack(0.4, ARM as u32, 0), Acked::Unmatched));
    }

    #[test]
    fn in_progress_restarts_the_retry_clock_and_accepted_takes_it_out() {
        let cfg = SessionConfig::new(1);
        let mut q = queue_with(ARM, CmdPurpose::User, 0.0);
        assert!(matches!(q.ack(0.8, ARM as u32, MavResult::MAV_RESULT_IN_PROGRESS as u8), Acked::InProgress));
        assert_eq!(q.poll_timeout(&cfg), Some(1.8));
        assert!(matches!(q.ack(0.9, ARM as u32, 0), Acked::Accepted(p) if p.id == CommandId(1)));
        assert_eq!(q.poll_timeout(&cfg), None);
    }

    #[test]
    fn one_command_of_an_id_in_flight_the_next_waits() {
        let mut q = queue_with(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, CmdPurpose::Interval, 0.0);
        let second = q.create(0.0, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, [1.0; 7], CmdPurpose::Interval);
        assert!(q.in_flight(second.cmd));
        q.defer(second);
        assert!(q.take_releasable(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL).is_none());
        let first = q.remove(0);
        assert_eq!(first.id, CommandId(1));
        let next = q.take_releasable(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL).expect("released");
        assert_eq!(next.id, CommandId(2));
    }
}
