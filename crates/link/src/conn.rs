//! Connection strings: where the flight controller is and how to reach it.
//!
//! Operators arrive with strings from three traditions: the mavlink crate's
//! (`udpin:0.0.0.0:14550`, `tcpout:127.0.0.1:5760`, `serial:/dev/ttyACM0:57600`),
//! MAVSDK's URLs (`udp://:14540`, `tcp://host:port`, `serial:///dev/ttyACM0:57600`)
//! and MAVProxy's (`tcp:127.0.0.1:5760`). They are parsed once, here, into one
//! closed enum, and displayed back in the canonical mavlink-crate form so logs
//! and configuration always show the same spelling for the same endpoint.

use std::fmt;

use thiserror::Error;

/// Default baud rate when a serial string names only the device.
pub const DEFAULT_SERIAL_BAUD: u32 = 57_600;
/// MAVSDK's default UDP port for `udp://` / `udpin://` without a port.
pub const DEFAULT_UDP_PORT: u16 = 14_540;
/// MAVSDK's default TCP port for `tcp://` without a port.
pub const DEFAULT_TCP_PORT: u16 = 5_760;

/// A host (name or IP literal, IPv6 without brackets) and a port.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct HostPort {
    pub host: String,
    pub port: u16,
}

impl HostPort {
    pub fn new(host: impl Into<String>, port: u16) -> HostPort {
        HostPort {
            host: host.into(),
            port,
        }
    }

    /// The `host:port` form `tokio::net` lookups accept.
    pub fn to_socket_string(&self) -> String {
        self.to_string()
    }
}

impl fmt::Display for HostPort {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.host.contains(':') {
            write!(f, "[{}]:{}", self.host, self.port)
        } else {
            write!(f, "{}:{}", self.host, self.port)
        }
    }
}

/// Where the flight controller is and which side opens the connection.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub enum ConnectionSpec {
    /// Listen for UDP on `bind`; replies go to the last sender.
    UdpIn { bind: HostPort },
    /// Send UDP to `remote` (and receive its replies).
    UdpOut { remote: HostPort },
    /// Listen for one TCP client on `bind`.
    TcpIn { bind: HostPort },
    /// Connect to a TCP server (ArduPilot SITL listens on 5760), reconnecting on loss.
    TcpOut { remote: HostPort },
    /// A serial device at a baud rate.
    Serial { path: String, baud: u32 },
}

/// What was wrong with a connection string; every message shows a correct example.
#[derive(Clone, Debug, PartialEq, Eq, Error)]
pub enum ConnSpecError {
    #[error(
        "connection string is empty; expected e.g. `udpin:0.0.0.0:14550`, `tcpout:127.0.0.1:5760` or `serial:/dev/ttyACM0:57600`"
    )]
    Empty,
    #[error(
        "unknown connection kind in `{input}`; expected one of udpin:, udpout:, tcpin:, tcpout:, serial:, udp://, udpin://, udpout://, tcp://, tcpin://, tcpout://, serial:// (e.g. `udpin:0.0.0.0:14550`)"
    )]
    UnknownScheme { input: String },
    #[error("`{input}` has no port; expected e.g. `{example}`")]
    MissingPort {
        input: String,
        example: &'static str,
    },
    #[error("`{input}`: port `{port}` is not a number from 1 to 65535; expected e.g. `{example}`")]
    BadPort {
        input: String,
        port: String,
        example: &'static str,
    },
    #[error("`{input}` has no host to send to; expected e.g. `{example}`")]
    MissingHost {
        input: String,
        example: &'static str,
    },
    #[error("`{input}` names no serial device; expected e.g. `serial:/dev/ttyACM0:57600`")]
    MissingDevice { input: String },
    #[error(
        "`{input}`: baud rate `{baud}` is not a positive number; expected e.g. `serial:/dev/ttyACM0:57600`"
    )]
    BadBaud { input: String, baud: String },
}

#[derive(Copy, Clone)]
enum Kind {
    UdpIn,
    UdpOut,
    TcpIn,
    TcpOut,
}

impl Kind {
    fn example(self) -> &'static str {
        match self {
            Kind::UdpIn => "udpin:0.0.0.0:14550",
            Kind::UdpOut => "udpout:127.0.0.1:14550",
            Kind::TcpIn => "tcpin:0.0.0.0:5760",
            Kind::TcpOut => "tcpout:127.0.0.1:5760",
        }
    }

    fn listens(self) -> bool {
        matches!(self, Kind::UdpIn | Kind::TcpIn)
    }
}

impl ConnectionSpec {
    /// Parses any of the accepted spellings; see the module documentation.
    pub fn parse(input: &str) -> Result<ConnectionSpec, ConnSpecError> {
        let s = input.trim();
        if s.is_empty() {
            return Err(ConnSpecError::Empty);
        }
        // URL forms first: `udpin://` must not be taken for `udpin:` + `//...`.
        let url_forms: [(&str, Kind, Option<u16>); 6] = [
            ("udp://", Kind::UdpIn, Some(DEFAULT_UDP_PORT)),
            ("udpin://", Kind::UdpIn, Some(DEFAULT_UDP_PORT)),
            ("udpout://", Kind::UdpOut, None),
            ("tcp://", Kind::TcpOut, Some(DEFAULT_TCP_PORT)),
            ("tcpout://", Kind::TcpOut, Some(DEFAULT_TCP_PORT)),
            ("tcpin://", Kind::TcpIn, Some(DEFAULT_TCP_PORT)),
        ];
        for (prefix, kind, default_port) in url_forms {
            if let Some(rest) = strip_prefix_ignore_case(s, prefix) {
                return net_spec(input, kind, rest, default_port);
            }
        }
        if let Some(rest) = strip_prefix_ignore_case(s, "serial://") {
            return serial_spec(input, rest);
        }
        let colon_forms: [(&str, Kind); 6] = [
            ("udpin:", Kind::UdpIn),
            ("udpout:", Kind::UdpOut),
            ("tcpin:", Kind::TcpIn),
            ("tcpout:", Kind::TcpOut),
            ("udp:", Kind::UdpIn),
            ("tcp:", Kind::TcpOut),
        ];
        for (prefix, kind) in colon_forms {
            if let Some(rest) = strip_prefix_ignore_case(s, prefix) {
                return net_spec(input, kind, rest, None);
            }
        }
        if let Some(rest) = strip_prefix_ignore_case(s, "serial:") {
            return serial_spec(input, rest);
        }
        Err(ConnSpecError::UnknownScheme {
            input: input.to_string(),
        })
    }
}

fn strip_prefix_ignore_case<'a>(s: &'a str, prefix: &str) -> Option<&'a str> {
    let head = s.get(..prefix.len())?;
    head.eq_ignore_ascii_case(prefix)
        .then(|| &s[prefix.len()..])
}

fn net_spec(
    input: &str,
    kind: Kind,
    rest: &str,
    default_port: Option<u16>,
) -> Result<ConnectionSpec, ConnSpecError> {
    let example = kind.example();
    let rest = rest.trim_end_matches('/');
    let (host, port_text) = split_host_port(rest);
    let port = match port_text {
        Some(p) if !p.is_empty() => match p.parse::<u16>() {
            Ok(port) if port != 0 => port,
            _ => {
                return Err(ConnSpecError::BadPort {
                    input: input.to_string(),
                    port: p.to_string(),
                    example,
                });
            }
        },
        _ => match default_port {
            Some(port) => port,
            None => {
                return Err(ConnSpecError::MissingPort {
                    input: input.to_string(),
                    example,
                });
            }
        },
    };
    let host = if host.is_empty() {
        if kind.listens() {
            "0.0.0.0".to_string()
        } else {
            return Err(ConnSpecError::MissingHost {
                input: input.to_string(),
                example,
            });
        }
    } else {
        host.to_string()
    };
    let hp = HostPort { host, port };
    Ok(match kind {
        Kind::UdpIn => ConnectionSpec::UdpIn { bind: hp },
        Kind::UdpOut => ConnectionSpec::UdpOut { remote: hp },
        Kind::TcpIn => ConnectionSpec::TcpIn { bind: hp },
        Kind::TcpOut => ConnectionSpec::TcpOut { remote: hp },
    })
}

/// Splits `host:port`, `[v6]:port`, `:port` or a bare `host`.
fn split_host_port(s: &str) -> (&str, Option<&str>) {
    if let Some(after_bracket) = s.strip_prefix('[')
        && let Some((host, tail)) = after_bracket.split_once(']')
    {
        return (host, tail.strip_prefix(':'));
    }
    match s.rsplit_once(':') {
        Some((host, port)) => (host, Some(port)),
        None => (s, None),
    }
}

fn serial_spec(input: &str, rest: &str) -> Result<ConnectionSpec, ConnSpecError> {
    let (path, baud) = match rest.rsplit_once(':') {
        Some((path, baud_text)) => {
            let baud = baud_text.parse::<u32>().ok().filter(|b| *b > 0);
            match baud {
                Some(b) => (path, b),
                None => {
                    return Err(ConnSpecError::BadBaud {
                        input: input.to_string(),
                        baud: baud_text.to_string(),
                    });
                }
            }
        }
        None => (rest, DEFAULT_SERIAL_BAUD),
    };
    if path.is_empty() {
        return Err(ConnSpecError::MissingDevice {
            input: input.to_string(),
        });
    }
    Ok(ConnectionSpec::Serial {
        path: path.to_string(),
        baud,
    })
}

impl fmt::Display for ConnectionSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ConnectionSpec::UdpIn { bind } => write!(f, "udpin:{bind}"),
            ConnectionSpec::UdpOut { remote } => write!(f, "udpout:{remote}"),
            ConnectionSpec::TcpIn { bind } => write!(f, "tcpin:{bind}"),
            ConnectionSpec::TcpOut { remote } => write!(f, "tcpout:{remote}"),
            ConnectionSpec::Serial { path, baud } => write!(f, "serial:{path}:{baud}"),
        }
    }
}

impl std::str::FromStr for ConnectionSpec {
    type Err = ConnSpecError;

    fn from_str(s: &str) -> Result<ConnectionSpec, ConnSpecError> {
        ConnectionSpec::parse(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn udpin(h: &str, p: u16) -> ConnectionSpec {
        ConnectionSpec::UdpIn {
            bind: HostPort::new(h, p),
        }
    }

    #[test]
    fn accepted_spellings_parse_to_the_same_endpoints() {
        let table: Vec<(&str, ConnectionSpec)> = vec![
            ("udpin:0.0.0.0:14550", udpin("0.0.0.0", 14550)),
            ("udpin::14550", udpin("0.0.0.0", 14550)),
            (
                "udpout:127.0.0.1:14550",
                ConnectionSpec::UdpOut {
                    remote: HostPort::new("127.0.0.1", 14550),
                },
            ),
            (
                "tcpin:0.0.0.0:5760",
                ConnectionSpec::TcpIn {
                    bind: HostPort::new("0.0.0.0", 5760),
                },
            ),
            (
                "tcpout:127.0.0.1:5760",
                ConnectionSpec::TcpOut {
                    remote: HostPort::new("127.0.0.1", 5760),
                },
            ),
            (
                "tcp:127.0.0.1:5760",
                ConnectionSpec::TcpOut {
                    remote: HostPort::new("127.0.0.1", 5760),
                },
            ),
            (
                "serial:/dev/ttyACM0:57600",
                ConnectionSpec::Serial {
                    path: "/dev/ttyACM0".into(),
                    baud: 57600,
                },
            ),
            (
                "serial:/dev/ttyUSB1",
                ConnectionSpec::Serial {
                    path: "/dev/ttyUSB1".into(),
                    baud: 57600,
                },
            ),
            ("udp://:14540", udpin("0.0.0.0", 14540)),
            ("udp://", udpin("0.0.0.0", 14540)),
            ("udp://192.168.1.5:14541", udpin("192.168.1.5", 14541)),
            ("udpin://0.0.0.0:14540", udpin("0.0.0.0", 14540)),
            (
                "udpout://10.0.0.2:14580",
                ConnectionSpec::UdpOut {
                    remote: HostPort::new("10.0.0.2", 14580),
                },
            ),
            (
                "tcp://localhost:5760",
                ConnectionSpec::TcpOut {
                    remote: HostPort::new("localhost", 5760),
                },
            ),
            (
                "tcpout://sitl:5762",
                ConnectionSpec::TcpOut {
                    remote: HostPort::new("sitl", 5762),
                },
            ),
            (
                "tcpin://:5760",
                ConnectionSpec::TcpIn {
                    bind: HostPort::new("0.0.0.0", 5760),
                },
            ),
            (
                "serial:///dev/ttyACM0:921600",
                ConnectionSpec::Serial {
                    path: "/dev/ttyACM0".into(),
                    baud: 921600,
                },
            ),
            (
                "udpout:[::1]:14550",
                ConnectionSpec::UdpOut {
                    remote: HostPort::new("::1", 14550),
                },
            ),
            ("  UDPIN:0.0.0.0:14550 ", udpin("0.0.0.0", 14550)),
        ];
        for (input, want) in table {
            assert_eq!(ConnectionSpec::parse(input), Ok(want), "input {input:?}");
        }
    }

    #[test]
    fn display_is_canonical_and_parses_back() {
        for input in [
            "udp://:14540",
            "tcp://localhost:5760",
            "serial:///dev/ttyACM0:57600",
            "udpout:[::1]:14550",
        ] {
            let spec = ConnectionSpec::parse(input).unwrap();
            let shown = spec.to_string();
            assert_eq!(
                ConnectionSpec::parse(&shown).unwrap(),
                spec,
                "{input} -> {shown}"
            );
        }
        assert_eq!(
            ConnectionSpec::parse("udp://:14540").unwrap().to_string(),
            "udpin:0.0.0.0:14540"
        );
        assert_eq!(
            ConnectionSpec::parse("tcp://h:1").unwrap().to_string(),
            "tcpout:h:1"
        );
        assert_eq!(
            ConnectionSpec::parse("serial:///dev/ttyS0:115200")
                .unwrap()
                .to_string(),
            "serial:/dev/ttyS0:115200"
        );
    }

    #[test]
    fn bad_strings_are_rejected_with_an_example() {
        type Check = fn(&ConnSpecError) -> bool;
        let cases: Vec<(&str, Check)> = vec![
            ("", |e| matches!(e, ConnSpecError::Empty)),
            ("http://x:1", |e| {
                matches!(e, ConnSpecError::UnknownScheme { .. })
            }),
            ("/dev/ttyACM0", |e| {
                matches!(e, ConnSpecError::UnknownScheme { .. })
            }),
            ("udpin:0.0.0.0", |e| {
                matches!(e, ConnSpecError::MissingPort { .. })
            }),
            ("udpout:127.0.0.1:", |e| {
                matches!(e, ConnSpecError::MissingPort { .. })
            }),
            ("udpout::14550", |e| {
                matches!(e, ConnSpecError::MissingHost { .. })
            }),
            ("tcpout::5760", |e| {
                matches!(e, ConnSpecError::MissingHost { .. })
            }),
            ("udpout://:14550", |e| {
                matches!(e, ConnSpecError::MissingHost { .. })
            }),
            ("tcpout:127.0.0.1:99999", |e| {
                matches!(e, ConnSpecError::BadPort { .. })
            }),
            ("udpin:0.0.0.0:abc", |e| {
                matches!(e, ConnSpecError::BadPort { .. })
            }),
            ("udpin:0.0.0.0:0", |e| {
                matches!(e, ConnSpecError::BadPort { .. })
            }),
            ("serial::57600", |e| {
                matches!(e, ConnSpecError::MissingDevice { .. })
            }),
            ("serial:/dev/ttyACM0:fast", |e| {
                matches!(e, ConnSpecError::BadBaud { .. })
            }),
        ];
        for (input, check) in cases {
            let err = ConnectionSpec::parse(input).expect_err(input);
            assert!(check(&err), "{input:?} gave {err:?}");
            let text = err.to_string();
            assert!(
                text.contains("e.g.") || text.contains("expected"),
                "{input:?}: {text}"
            );
        }
        let err = ConnectionSpec::parse("tcpout:127.0.0.1")
            .unwrap_err()
            .to_string();
        assert!(err.contains("tcpout:127.0.0.1:5760"), "{err}");
    }
}
