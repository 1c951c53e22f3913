//! A vehicle endpoint as a mission file writes it: `udpin:ADDR:PORT` or
//! `udpout:ADDR:PORT`, shared by the UDP driver and the GCS forwarder.

use super::error::LinkError;
use std::net::SocketAddr;
use std::str::FromStr;

/// Where and how to reach vehicles (a vehicle, or a radio in front of
/// several).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum EndpointSpec {
    /// We listen on ADDR:PORT; vehicles send first; we reply to their address.
    UdpIn(SocketAddr),
    /// We send to ADDR:PORT first (from an ephemeral local port).
    UdpOut(SocketAddr),
}

impl EndpointSpec {
    /// The socket address in the endpoint.
    pub fn addr(&self) -> SocketAddr {
        match *self {
            Self::UdpIn(a) | Self::UdpOut(a) => a,
        }
    }
}

impl FromStr for EndpointSpec {
    type Err = LinkError;

    /// Parses `udpin:ADDR:PORT` or `udpout:ADDR:PORT`; the error says what
    /// is wrong with the string.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = |why: String| LinkError::BadEndpoint(format!("`{s}`: {why}"));
        let (kind, rest) =
            s.split_once(':').ok_or_else(|| bad("expected udpin:ADDR:PORT or udpout:ADDR:PORT".into()))?;
        let addr: SocketAddr = rest.parse().map_err(|_| bad(format!("`{rest}` is not an ADDR:PORT")))?;
        match kind {
            "udpin" => Ok(Self::UdpIn(addr)),
            "udpout" if addr.port() == 0 || addr.ip().is_unspecified() => {
                Err(bad(format!("cannot send to {addr}")))
            }
            "udpout" => Ok(Self::UdpOut(addr)),
            _ => Err(bad(format!("unknown endpoint kind `{kind}` (udpin or udpout)"))),
        }
    }
}

impl std::fmt::Display for EndpointSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::UdpIn(a) => write!(f, "udpin:{a}"),
            Self::UdpOut(a) => write!(f, "udpout:{a}"),
        }
    }
}
