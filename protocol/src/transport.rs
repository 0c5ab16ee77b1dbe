//! Byte-stream transports: serial (tokio-serial, including a pseudo-terminal pair for tests),
//! TCP and in-memory. The link layer sees only [`ByteStream`].

use std::fmt;
use std::io;
use std::path::PathBuf;
use std::str::FromStr;
use tokio::io::{AsyncRead, AsyncWrite};

/// Anything the codec can run over.
pub trait ByteStream: AsyncRead + AsyncWrite + Send + Unpin + 'static {}
impl<T: AsyncRead + AsyncWrite + Send + Unpin + 'static> ByteStream for T {}

/// A boxed byte stream.
pub type BoxedStream = Box<dyn ByteStream>;

/// Default serial speed: what a 1600 m RS-485 tether carries comfortably.
pub const DEFAULT_BAUD: u32 = 115_200;

/// Where the robot is: `serial:PATH[@BAUD]` or `tcp:HOST:PORT`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkAddr {
    /// A serial port (or a pseudo-terminal).
    Serial {
        /// Device path.
        path: PathBuf,
        /// Bits per second.
        baud: u32,
    },
    /// A TCP peer, `host:port`.
    Tcp(String),
}

/// A link address that does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid link address {input:?}: {why} (expected serial:PATH[@BAUD] or tcp:HOST:PORT)")]
pub struct BadLinkAddr {
    /// What was given.
    pub input: String,
    /// What is wrong.
    pub why: &'static str,
}

impl FromStr for LinkAddr {
    type Err = BadLinkAddr;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = |why| BadLinkAddr { input: s.to_owned(), why };
        if let Some(rest) = s.strip_prefix("serial:") {
            let (path, baud) = match rest.rsplit_once('@') {
                Some((p, b)) => (p, b.parse::<u32>().map_err(|_| bad("baud rate is not a number"))?),
                None => (rest, DEFAULT_BAUD),
            };
            if path.is_empty() {
                return Err(bad("empty serial path"));
            }
            if !(300..=4_000_000).contains(&baud) {
                return Err(bad("baud rate must be 300..=4000000"));
            }
            Ok(LinkAddr::Serial { path: path.into(), baud })
        } else if let Some(rest) = s.strip_prefix("tcp:") {
            match rest.rsplit_once(':') {
                Some((host, port)) if !host.is_empty() && port.parse::<u16>().is_ok() => {
                    Ok(LinkAddr::Tcp(rest.to_owned()))
                }
                _ => Err(bad("TCP address must be HOST:PORT")),
            }
        } else {
            Err(bad("unknown scheme"))
        }
    }
}

impl fmt::Display for LinkAddr {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LinkAddr::Serial { path, baud } => write!(f, "serial:{}@{baud}", path.display()),
            LinkAddr::Tcp(a) => write!(f, "tcp:{a}"),
        }
    }
}

/// Open a link address.
pub async fn connect(addr: &LinkAddr) -> io::Result<BoxedStream> {
    match addr {
        LinkAddr::Serial { path, baud } => Ok(Box::new(open_serial(path, *baud)?)),
        LinkAddr::Tcp(a) => {
            let s = tokio::net::TcpStream::connect(a).await?;
            s.set_nodelay(true)?;
            Ok(Box::new(s))
        }
    }
}

/// Open a serial port, 8N1, no flow control.
pub fn open_serial(path: &std::path::Path, baud: u32) -> io::Result<tokio_serial::SerialStream> {
    use tokio_serial::SerialPortBuilderExt;
    let port = tokio_serial::new(path.to_string_lossy(), baud)
        .data_bits(tokio_serial::DataBits::Eight)
        .parity(tokio_serial::Parity::None)
        .stop_bits(tokio_serial::StopBits::One)
        .flow_control(tokio_serial::FlowControl::None)
        .open_native_async()?;
    // Bytes queued before we opened belong to an earlier session: drop them.
    tokio_serial::SerialPort::clear(&port, tokio_serial::ClearBuffer::Input)?;
    Ok(port)
}

/// A pseudo-terminal pair: the master end, and the slave's path for the other side to open.
/// The slave end is returned too, kept open so the master never sees a hang-up while the
/// other side reopens the path; the caller must not read from it.
pub fn pty_pair() -> io::Result<(tokio_serial::SerialStream, tokio_serial::SerialStream, PathBuf)> {
    use tokio_serial::SerialPort;
    // The slave end from `pair()` holds no lock, so the other side's exclusive open succeeds.
    let (master, slave) = tokio_serial::SerialStream::pair()?;
    let path = slave.name().ok_or_else(|| io::Error::other("pseudo-terminal has no slave name"))?;
    Ok((master, slave, PathBuf::from(path)))
}

/// An in-memory pair of connected streams (tests, and `station --sim`).
pub fn memory_pair(buffer: usize) -> (tokio::io::DuplexStream, tokio::io::DuplexStream) {
    tokio::io::duplex(buffer)
}
