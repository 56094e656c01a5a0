//! Fault injection commands, shared by the config (`[[fault]]`), the command line
//! (`--fault AT_MS:COMMAND`) and the runtime control socket.
//!
//! | command | effect |
//! | --- | --- |
//! | `drop-heartbeat NODE` | the node stops sending heartbeats (it keeps working) |
//! | `resume-heartbeat NODE` | heartbeats again |
//! | `fault NODE [CODE]` | drive fault: EMCY CODE (hex, default 2310 over-current), Fault state |
//! | `block NODE` / `unblock NODE` | the joint is mechanically blocked: a following error follows |
//! | `slow NODE MS` | every answer of the node (TPDO, SDO, heartbeat) is delayed by MS |
//! | `silence NODE` / `unsilence NODE` | the node sends nothing at all (power loss of its CAN side) |
//! | `reset NODE` | power cycle: the node reboots (boot-up message, power-up dictionary) |
//! | `clear` | every injection above is undone (faults stay until a fault reset) |
//! | `status` | one line per node: NMT and CiA 402 state, position |
//!
//! `NODE` is a node id or `all`.

/// Which nodes a command addresses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    /// One node.
    Node(u8),
    /// Every simulated node.
    All,
}

impl Target {
    /// Whether `node` is addressed.
    pub fn matches(self, node: u8) -> bool {
        match self {
            Self::Node(n) => n == node,
            Self::All => true,
        }
    }
}

/// One fault injection command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultCommand {
    /// Stop or resume heartbeats.
    Heartbeat(Target, bool),
    /// Raise a drive fault with this EMCY code.
    Fault(Target, u16),
    /// Block or free the joint.
    Block(Target, bool),
    /// Delay every answer by this many ms (0: off).
    Slow(Target, u32),
    /// Silence or unsilence the node.
    Silence(Target, bool),
    /// Power cycle.
    Reset(Target),
    /// Undo every injection.
    Clear,
    /// Report the state.
    Status,
}

impl FaultCommand {
    /// Parses a command line such as `fault 3 8611`.
    pub fn parse(text: &str) -> Result<Self, String> {
        let words: Vec<&str> = text.split_whitespace().collect();
        let target = |i: usize| -> Result<Target, String> {
            let w = words
                .get(i)
                .ok_or_else(|| format!("{text:?}: expected a node id or `all`"))?;
            if *w == "all" {
                return Ok(Target::All);
            }
            w.parse::<u8>()
                .ok()
                .filter(|n| (1..=127).contains(n))
                .map(Target::Node)
                .ok_or_else(|| {
                    format!("{text:?}: expected a node id 1..=127 or `all`, found {w:?}")
                })
        };
        let arity = |n: usize| -> Result<(), String> {
            if words.len() > n {
                Err(format!("{text:?}: unexpected {:?}", words[n]))
            } else {
                Ok(())
            }
        };
        let cmd = match words.first().copied() {
            Some("drop-heartbeat") => Self::Heartbeat(target(1)?, false),
            Some("resume-heartbeat") => Self::Heartbeat(target(1)?, true),
            Some("fault") => {
                let code = match words.get(2) {
                    Some(c) => u16::from_str_radix(c.trim_start_matches("0x"), 16)
                        .map_err(|_| format!("{text:?}: expected a hex EMCY code, found {c:?}"))?,
                    None => canopen::emcy::code::OVERCURRENT,
                };
                arity(3)?;
                return Ok(Self::Fault(target(1)?, code));
            }
            Some("block") => Self::Block(target(1)?, true),
            Some("unblock") => Self::Block(target(1)?, false),
            Some("slow") => {
                let ms = words
                    .get(2)
                    .and_then(|w| w.parse::<u32>().ok())
                    .ok_or_else(|| format!("{text:?}: expected a delay in ms"))?;
                arity(3)?;
                return Ok(Self::Slow(target(1)?, ms));
            }
            Some("silence") => Self::Silence(target(1)?, true),
            Some("unsilence") => Self::Silence(target(1)?, false),
            Some("reset") => Self::Reset(target(1)?),
            Some("clear") => {
                arity(1)?;
                return Ok(Self::Clear);
            }
            Some("status") => {
                arity(1)?;
                return Ok(Self::Status);
            }
            _ => {
                return Err(format!(
                    "{text:?}: unknown command; expected drop-heartbeat, resume-heartbeat, fault, \
                     block, unblock, slow, silence, unsilence, reset, clear or status"
                ));
            }
        };
        arity(2)?;
        Ok(cmd)
    }

    /// Parses `AT_MS:COMMAND` (the `--fault` argument).
    pub fn parse_scheduled(text: &str) -> Result<(u64, Self), String> {
        let (at, cmd) = text.split_once(':').ok_or_else(|| {
            format!("{text:?}: expected AT_MS:COMMAND, e.g. 2000:drop-heartbeat 3")
        })?;
        let at = at
            .trim()
            .parse()
            .map_err(|_| format!("{text:?}: expected a time in ms before ':'"))?;
        Ok((at, Self::parse(cmd)?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_parse() {
        let ok = [
            (
                "drop-heartbeat 3",
                FaultCommand::Heartbeat(Target::Node(3), false),
            ),
            (
                "resume-heartbeat all",
                FaultCommand::Heartbeat(Target::All, true),
            ),
            ("fault 2", FaultCommand::Fault(Target::Node(2), 0x2310)),
            ("fault 2 8611", FaultCommand::Fault(Target::Node(2), 0x8611)),
            ("block 1", FaultCommand::Block(Target::Node(1), true)),
            ("slow 4 30", FaultCommand::Slow(Target::Node(4), 30)),
            ("silence 5", FaultCommand::Silence(Target::Node(5), true)),
            ("reset 6", FaultCommand::Reset(Target::Node(6))),
            ("clear", FaultCommand::Clear),
            (" status ", FaultCommand::Status),
        ];
        for (text, want) in ok {
            assert_eq!(FaultCommand::parse(text), Ok(want), "{text}");
        }
        for bad in [
            "",
            "fault",
            "fault 0",
            "fault 200",
            "slow 3",
            "clear 1",
            "block 1 2",
            "explode 1",
            "fault 1 xyz",
        ] {
            assert!(FaultCommand::parse(bad).is_err(), "{bad:?}");
        }
        assert_eq!(
            FaultCommand::parse_scheduled("1500:reset 2"),
            Ok((1500, FaultCommand::Reset(Target::Node(2))))
        );
        assert!(FaultCommand::parse_scheduled("reset 2").is_err());
    }
}
