//! CiA 402 drive profile: the power state machine (controlword 0x6040, statusword 0x6041),
//! modes of operation (0x6060, display 0x6061) and the objects of cyclic synchronous
//! position mode (CSP, mode 8).
//!
//! ```text
//!  Not Ready to Switch On --(auto)--> Switch On Disabled <--------------------------+
//!        shutdown |  ^ disable voltage / quick stop                                 |
//!                 v  |                                                              |
//!  Ready to Switch On <--shutdown-- Switched On <--disable op-- Operation Enabled    |
//!          switch on ------------->     enable op --------->        | quick stop    |
//!                                                                   v               |
//!                   enable op (option 5..8) <-- Quick Stop Active --(disable voltage)+
//!  any --fault--> Fault Reaction Active --(auto)--> Fault --fault reset--> Switch On Disabled
//! ```
//!
//! [`Drive`] is the drive side (what `joint_sim` runs); [`command_towards_enabled`] is the
//! master side (what `arm_driver` sends each cycle).

use crate::od::Address;

/// Controlword (RW, UNSIGNED16).
pub const CONTROLWORD: Address = Address::new(0x6040, 0);
/// Statusword (RO, UNSIGNED16).
pub const STATUSWORD: Address = Address::new(0x6041, 0);
/// Quick stop option code (RW, INTEGER16).
pub const QUICK_STOP_OPTION: Address = Address::new(0x605A, 0);
/// Modes of operation (RW, INTEGER8).
pub const MODES_OF_OPERATION: Address = Address::new(0x6060, 0);
/// Modes of operation display (RO, INTEGER8).
pub const MODES_OF_OPERATION_DISPLAY: Address = Address::new(0x6061, 0);
/// Position actual value (RO, INTEGER32, counts).
pub const POSITION_ACTUAL: Address = Address::new(0x6064, 0);
/// Following error window (RW, UNSIGNED32, counts).
pub const FOLLOWING_ERROR_WINDOW: Address = Address::new(0x6065, 0);
/// Following error time out (RW, UNSIGNED16, ms).
pub const FOLLOWING_ERROR_TIMEOUT: Address = Address::new(0x6066, 0);
/// Velocity actual value (RO, INTEGER32, counts/s).
pub const VELOCITY_ACTUAL: Address = Address::new(0x606C, 0);
/// Torque actual value (RO, INTEGER16, per mille of rated torque).
pub const TORQUE_ACTUAL: Address = Address::new(0x6077, 0);
/// Target position (RW, INTEGER32, counts).
pub const TARGET_POSITION: Address = Address::new(0x607A, 0);
/// Quick stop deceleration (RW, UNSIGNED32, counts/s²).
pub const QUICK_STOP_DECELERATION: Address = Address::new(0x6085, 0);
/// Interpolation time period value (RW, UNSIGNED8; with index -3 below: ms units).
pub const INTERPOLATION_PERIOD: Address = Address::new(0x60C2, 1);

/// Cyclic synchronous position mode.
pub const MODE_CSP: i8 = 8;

/// Statusword bits.
pub mod sw {
    /// Ready to switch on.
    pub const READY_TO_SWITCH_ON: u16 = 1 << 0;
    /// Switched on.
    pub const SWITCHED_ON: u16 = 1 << 1;
    /// Operation enabled.
    pub const OPERATION_ENABLED: u16 = 1 << 2;
    /// Fault.
    pub const FAULT: u16 = 1 << 3;
    /// Voltage enabled.
    pub const VOLTAGE_ENABLED: u16 = 1 << 4;
    /// Quick stop (active low: 0 = quick stop active).
    pub const QUICK_STOP: u16 = 1 << 5;
    /// Switch on disabled.
    pub const SWITCH_ON_DISABLED: u16 = 1 << 6;
    /// Warning.
    pub const WARNING: u16 = 1 << 7;
    /// Remote: the controlword is processed.
    pub const REMOTE: u16 = 1 << 9;
    /// Target reached.
    pub const TARGET_REACHED: u16 = 1 << 10;
    /// Internal limit active.
    pub const INTERNAL_LIMIT: u16 = 1 << 11;
    /// CSP: the drive follows the target position.
    pub const FOLLOWING_TARGET: u16 = 1 << 12;
    /// CSP: following error.
    pub const FOLLOWING_ERROR: u16 = 1 << 13;
}

/// Controlword values of the device control commands.
pub mod cw {
    /// Shutdown: to Ready to Switch On.
    pub const SHUTDOWN: u16 = 0x0006;
    /// Switch on: to Switched On (also "disable operation").
    pub const SWITCH_ON: u16 = 0x0007;
    /// Enable operation (switch on + enable operation).
    pub const ENABLE_OPERATION: u16 = 0x000F;
    /// Disable voltage: to Switch On Disabled.
    pub const DISABLE_VOLTAGE: u16 = 0x0000;
    /// Quick stop.
    pub const QUICK_STOP: u16 = 0x0002;
    /// Fault reset (acts on the rising edge of bit 7).
    pub const FAULT_RESET: u16 = 0x0080;
}

/// The power states.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    /// Not ready to switch on (initialising).
    NotReadyToSwitchOn,
    /// Switch on disabled.
    SwitchOnDisabled,
    /// Ready to switch on.
    ReadyToSwitchOn,
    /// Switched on (power stage on, no torque control).
    SwitchedOn,
    /// Operation enabled: the drive follows its setpoints.
    OperationEnabled,
    /// Quick stop active: the drive stops on the quick stop ramp.
    QuickStopActive,
    /// Fault reaction active.
    FaultReactionActive,
    /// Fault.
    Fault,
}

impl State {
    /// Decodes a statusword (CiA 402 table of state bits); `None` for a pattern that is no
    /// state.
    pub fn from_statusword(s: u16) -> Option<Self> {
        Some(match (s & 0x4F, s & 0x6F) {
            (0x00, _) => Self::NotReadyToSwitchOn,
            (0x40, _) => Self::SwitchOnDisabled,
            (0x0F, _) => Self::FaultReactionActive,
            (0x08, _) => Self::Fault,
            (_, 0x21) => Self::ReadyToSwitchOn,
            (_, 0x23) => Self::SwitchedOn,
            (_, 0x27) => Self::OperationEnabled,
            (_, 0x07) => Self::QuickStopActive,
            _ => return None,
        })
    }

    /// The state bits of the statusword (bits 0..=6).
    pub fn statusword_bits(self) -> u16 {
        match self {
            Self::NotReadyToSwitchOn => 0x00,
            Self::SwitchOnDisabled => 0x40,
            Self::ReadyToSwitchOn => 0x21 | sw::VOLTAGE_ENABLED,
            Self::SwitchedOn => 0x23 | sw::VOLTAGE_ENABLED,
            Self::OperationEnabled => 0x27 | sw::VOLTAGE_ENABLED,
            Self::QuickStopActive => 0x07 | sw::VOLTAGE_ENABLED,
            Self::FaultReactionActive => 0x0F,
            Self::Fault => 0x08,
        }
    }

    /// Whether the drive may move on its own setpoints in this state.
    pub fn is_enabled(self) -> bool {
        self == Self::OperationEnabled
    }
}

/// A device control command decoded from a controlword.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// Shutdown.
    Shutdown,
    /// Switch on / disable operation.
    SwitchOn,
    /// Switch on + enable operation.
    EnableOperation,
    /// Disable voltage.
    DisableVoltage,
    /// Quick stop.
    QuickStop,
    /// Fault reset (rising edge of bit 7).
    FaultReset,
}

impl Command {
    /// Decodes `cw`, given the previous controlword (for the fault reset edge). Bit 7 held
    /// high without an edge decodes as no command.
    pub fn decode(cw: u16, previous: u16) -> Option<Self> {
        if cw & 0x80 != 0 {
            return (previous & 0x80 == 0).then_some(Self::FaultReset);
        }
        if cw & 0x02 == 0 {
            return Some(Self::DisableVoltage);
        }
        if cw & 0x04 == 0 {
            return Some(Self::QuickStop);
        }
        Some(match cw & 0x0F {
            0x06 | 0x0E => Self::Shutdown,
            0x07 => Self::SwitchOn,
            0x0F => Self::EnableOperation,
            _ => return None,
        })
    }
}

/// Quick stop option code (0x605A), the subset the simulated drive supports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QuickStopOption {
    /// 0: disable the drive function at once (coast).
    Disable,
    /// 1, 2: stop on a ramp, then Switch On Disabled.
    RampThenDisable,
    /// 5, 6: stop on a ramp and stay in Quick Stop Active.
    RampAndStay,
}

impl QuickStopOption {
    /// From the object's value; other codes fall back to [`QuickStopOption::RampAndStay`].
    pub fn from_code(code: i64) -> Self {
        match code {
            0 => Self::Disable,
            1..=4 => Self::RampThenDisable,
            _ => Self::RampAndStay,
        }
    }
}

/// The drive side of the state machine.
#[derive(Debug, Clone)]
pub struct Drive {
    state: State,
    last_controlword: u16,
}

impl Default for Drive {
    fn default() -> Self {
        Self::new()
    }
}

impl Drive {
    /// A drive just powered up: Not Ready to Switch On until [`Drive::initialised`].
    pub fn new() -> Self {
        Self {
            state: State::NotReadyToSwitchOn,
            last_controlword: 0,
        }
    }

    /// The state.
    pub fn state(&self) -> State {
        self.state
    }

    /// Transition 1: initialisation done.
    pub fn initialised(&mut self) {
        if self.state == State::NotReadyToSwitchOn {
            self.state = State::SwitchOnDisabled;
        }
    }

    /// Applies a controlword; returns the new state when it changed.
    pub fn on_controlword(&mut self, cw: u16, option: QuickStopOption) -> Option<State> {
        let previous = std::mem::replace(&mut self.last_controlword, cw);
        let command = Command::decode(cw, previous)?;
        use Command as C;
        use State as S;
        let next = match (self.state, command) {
            (S::SwitchOnDisabled, C::Shutdown) => S::ReadyToSwitchOn,
            (S::ReadyToSwitchOn, C::SwitchOn) => S::SwitchedOn,
            (S::ReadyToSwitchOn, C::EnableOperation) => S::OperationEnabled,
            (S::SwitchedOn, C::EnableOperation) => S::OperationEnabled,
            (S::OperationEnabled, C::SwitchOn) => S::SwitchedOn,
            (S::SwitchedOn | S::OperationEnabled, C::Shutdown) => S::ReadyToSwitchOn,
            (S::ReadyToSwitchOn | S::SwitchedOn, C::DisableVoltage | C::QuickStop) => {
                S::SwitchOnDisabled
            }
            (S::OperationEnabled, C::DisableVoltage) => S::SwitchOnDisabled,
            (S::OperationEnabled, C::QuickStop) => match option {
                QuickStopOption::Disable => S::SwitchOnDisabled,
                _ => S::QuickStopActive,
            },
            (S::QuickStopActive, C::DisableVoltage) => S::SwitchOnDisabled,
            (S::QuickStopActive, C::EnableOperation) if option == QuickStopOption::RampAndStay => {
                S::OperationEnabled
            }
            (S::Fault, C::FaultReset) => S::SwitchOnDisabled,
            _ => return None,
        };
        (next != self.state).then(|| {
            self.state = next;
            next
        })
    }

    /// Transition 13: a fault occurred.
    pub fn fault(&mut self) {
        if !matches!(self.state, State::Fault | State::FaultReactionActive) {
            self.state = State::FaultReactionActive;
        }
    }

    /// Transition 14: the fault reaction is complete.
    pub fn fault_reaction_done(&mut self) {
        if self.state == State::FaultReactionActive {
            self.state = State::Fault;
        }
    }

    /// Transition 12 (automatic, options 1..=4): the quick stop ramp is complete.
    pub fn quick_stop_done(&mut self, option: QuickStopOption) {
        if self.state == State::QuickStopActive && option == QuickStopOption::RampThenDisable {
            self.state = State::SwitchOnDisabled;
        }
    }

    /// The statusword: state bits, remote, plus `extra` (target reached, following error...).
    pub fn statusword(&self, extra: u16) -> u16 {
        self.state.statusword_bits() | sw::REMOTE | (extra & !0x7F)
    }
}

/// The controlword a master sends to move a drive in `state` one step towards Operation
/// Enabled. `previous` is the controlword sent last (a fault reset needs a rising edge of
/// bit 7, so after a fault reset the next one is a plain shutdown first). `allow_fault_reset`
/// false leaves a faulted drive in Fault (the master reports it instead).
pub fn command_towards_enabled(state: State, previous: u16, allow_fault_reset: bool) -> u16 {
    match state {
        State::NotReadyToSwitchOn | State::FaultReactionActive => cw::DISABLE_VOLTAGE,
        State::SwitchOnDisabled => cw::SHUTDOWN,
        State::ReadyToSwitchOn => cw::SWITCH_ON,
        State::SwitchedOn | State::OperationEnabled => cw::ENABLE_OPERATION,
        // Leave quick stop through Switch On Disabled, so that the drive is re-enabled by
        // the full sequence (the master resets its setpoint to the actual position first).
        State::QuickStopActive => cw::DISABLE_VOLTAGE,
        State::Fault if allow_fault_reset && previous & cw::FAULT_RESET == 0 => cw::FAULT_RESET,
        State::Fault => cw::DISABLE_VOLTAGE,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statusword_decoding_table() {
        let cases = [
            (0x0000, State::NotReadyToSwitchOn),
            (0x0250, State::SwitchOnDisabled),
            (0x0231, State::ReadyToSwitchOn),
            (0x0233, State::SwitchedOn),
            (0x1237, State::OperationEnabled),
            (0x0217, State::QuickStopActive),
            (0x021F, State::FaultReactionActive),
            (0x0218, State::Fault),
            (0x0208, State::Fault),
        ];
        for (word, state) in cases {
            assert_eq!(State::from_statusword(word), Some(state), "{word:#06x}");
        }
        assert_eq!(State::from_statusword(0x0001), None);
        for s in [
            State::NotReadyToSwitchOn,
            State::SwitchOnDisabled,
            State::ReadyToSwitchOn,
            State::SwitchedOn,
            State::OperationEnabled,
            State::QuickStopActive,
            State::FaultReactionActive,
            State::Fault,
        ] {
            let d = Drive {
                state: s,
                last_controlword: 0,
            };
            assert_eq!(State::from_statusword(d.statusword(0)), Some(s));
        }
    }

    #[test]
    fn controlword_commands() {
        assert_eq!(Command::decode(0x06, 0), Some(Command::Shutdown));
        assert_eq!(Command::decode(0x07, 0), Some(Command::SwitchOn));
        assert_eq!(Command::decode(0x0F, 0), Some(Command::EnableOperation));
        assert_eq!(Command::decode(0x00, 0), Some(Command::DisableVoltage));
        assert_eq!(Command::decode(0x0D, 0), Some(Command::DisableVoltage));
        assert_eq!(Command::decode(0x02, 0), Some(Command::QuickStop));
        assert_eq!(Command::decode(0x0B, 0), Some(Command::QuickStop));
        assert_eq!(Command::decode(0x80, 0), Some(Command::FaultReset));
        assert_eq!(Command::decode(0x80, 0x80), None, "no edge");
    }

    /// Runs the master's sequence against the drive until Operation Enabled.
    fn enable(d: &mut Drive, allow_reset: bool) -> Vec<State> {
        let mut states = vec![d.state()];
        let mut last = 0;
        for _ in 0..10 {
            if d.state() == State::OperationEnabled {
                break;
            }
            let c = command_towards_enabled(d.state(), last, allow_reset);
            d.on_controlword(c, QuickStopOption::RampAndStay);
            last = c;
            if *states.last().unwrap() != d.state() {
                states.push(d.state());
            }
        }
        states
    }

    #[test]
    fn master_sequence_enables_and_recovers() {
        let mut d = Drive::new();
        d.initialised();
        assert_eq!(
            enable(&mut d, false),
            vec![
                State::SwitchOnDisabled,
                State::ReadyToSwitchOn,
                State::SwitchedOn,
                State::OperationEnabled
            ]
        );
        // Quick stop, then back through Switch On Disabled.
        assert_eq!(
            d.on_controlword(cw::QUICK_STOP, QuickStopOption::RampAndStay),
            Some(State::QuickStopActive)
        );
        assert_eq!(enable(&mut d, false).last(), Some(&State::OperationEnabled));
        // A fault stays unless a reset is allowed.
        d.fault();
        assert_eq!(d.state(), State::FaultReactionActive);
        d.fault_reaction_done();
        assert_eq!(enable(&mut d, false), vec![State::Fault]);
        assert_eq!(enable(&mut d, true).last(), Some(&State::OperationEnabled));
    }

    #[test]
    fn quick_stop_options_and_illegal_commands() {
        let mut d = Drive::new();
        d.initialised();
        enable(&mut d, false);
        assert_eq!(
            d.on_controlword(cw::QUICK_STOP, QuickStopOption::RampThenDisable),
            Some(State::QuickStopActive)
        );
        d.quick_stop_done(QuickStopOption::RampThenDisable);
        assert_eq!(d.state(), State::SwitchOnDisabled);
        // Enable operation from Switch On Disabled is not a transition.
        assert_eq!(
            d.on_controlword(cw::ENABLE_OPERATION, QuickStopOption::RampAndStay),
            None
        );
        enable(&mut d, false);
        assert_eq!(
            d.on_controlword(cw::QUICK_STOP, QuickStopOption::Disable),
            Some(State::SwitchOnDisabled)
        );
        // Quick stop from Ready to Switch On disables.
        d.on_controlword(cw::SHUTDOWN, QuickStopOption::RampAndStay);
        assert_eq!(d.state(), State::ReadyToSwitchOn);
        d.on_controlword(cw::QUICK_STOP, QuickStopOption::RampAndStay);
        assert_eq!(d.state(), State::SwitchOnDisabled);
    }
}
