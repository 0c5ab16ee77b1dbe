//! The winch driver: the drive's register map of `robot-stub/WINCH.md` over Modbus TCP or
//! RTU (tokio-modbus), behind [`WinchDriver`] so the control loop never sees Modbus.

use crate::control::{WinchReading, WinchSetpoint};
use futures::future::BoxFuture;
use protocol::transport;
use std::fmt;
use std::io;
use std::str::FromStr;
use tokio_modbus::prelude::*;

/// What the control loop needs of a winch drive.
pub trait WinchDriver: Send {
    /// Read the drive's state (and keep its watchdog alive).
    fn read(&mut self) -> BoxFuture<'_, io::Result<WinchReading>>;
    /// Set the drive's mode and setpoint.
    fn write(&mut self, sp: WinchSetpoint) -> BoxFuture<'_, io::Result<()>>;
}

/// Where the winch drive is: `tcp:HOST:PORT` or `rtu:PATH[@BAUD]`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum WinchAddr {
    /// Modbus TCP.
    Tcp(std::net::SocketAddr),
    /// Modbus RTU on a serial port.
    Rtu {
        /// Device.
        path: std::path::PathBuf,
        /// Bits per second.
        baud: u32,
    },
}

impl FromStr for WinchAddr {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if let Some(a) = s.strip_prefix("tcp:") {
            a.parse().map(WinchAddr::Tcp).map_err(|_| format!("winch address {s:?}: expected tcp:IP:PORT"))
        } else if let Some(r) = s.strip_prefix("rtu:") {
            let (path, baud) = match r.rsplit_once('@') {
                Some((p, b)) => {
                    (p, b.parse().map_err(|_| format!("winch address {s:?}: baud is not a number"))?)
                }
                None => (r, 19_200),
            };
            Ok(WinchAddr::Rtu { path: path.into(), baud })
        } else {
            Err(format!("winch address {s:?}: expected tcp:IP:PORT or rtu:PATH[@BAUD]"))
        }
    }
}

impl fmt::Display for WinchAddr {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            WinchAddr::Tcp(a) => write!(f, "tcp:{a}"),
            WinchAddr::Rtu { path, baud } => write!(f, "rtu:{}@{baud}", path.display()),
        }
    }
}

/// The drive's input registers (WINCH.md) as a reading; `None` if fewer than five.
pub fn decode_inputs(r: &[u16]) -> Option<WinchReading> {
    (r.len() >= 5).then(|| WinchReading {
        payout_m: f64::from(((u32::from(r[0]) << 16) | u32::from(r[1])) as i32) * 1e-3,
        line_speed_m_s: f64::from(r[2] as i16) * 1e-4,
        tension_n: f64::from(r[3]),
        faults: r[4],
    })
}

/// The holding registers from `MODE` on that set `sp` (WINCH.md).
pub fn encode_setpoint(sp: WinchSetpoint) -> Vec<u16> {
    match sp {
        WinchSetpoint::Lock => vec![0],
        WinchSetpoint::Speed(v) => vec![1, ((v * 1e4).round().clamp(-1667.0, 1667.0) as i16) as u16],
        WinchSetpoint::Tension(t) => vec![2, 0, t.round().clamp(0.0, 4000.0) as u16],
    }
}

/// A winch drive on Modbus.
pub struct ModbusWinch {
    ctx: tokio_modbus::client::Context,
    watchdog: u16,
}

fn modbus_err(e: impl fmt::Display) -> io::Error {
    io::Error::other(format!("modbus: {e}"))
}

impl ModbusWinch {
    /// Connect to a drive.
    pub async fn connect(addr: &WinchAddr) -> io::Result<ModbusWinch> {
        let ctx = match addr {
            WinchAddr::Tcp(a) => tokio_modbus::client::tcp::connect(*a).await?,
            WinchAddr::Rtu { path, baud } => {
                let port = transport::open_serial(path, *baud)?;
                tokio_modbus::client::rtu::attach_slave(port, Slave(1))
            }
        };
        Ok(ModbusWinch { ctx, watchdog: 0 })
    }

    async fn do_read(&mut self) -> io::Result<WinchReading> {
        self.watchdog = self.watchdog.wrapping_add(1);
        self.ctx.write_single_register(4, self.watchdog).await.map_err(modbus_err)?.map_err(modbus_err)?;
        let r = self.ctx.read_input_registers(0, 8).await.map_err(modbus_err)?.map_err(modbus_err)?;
        decode_inputs(&r).ok_or_else(|| modbus_err("short read"))
    }

    async fn do_write(&mut self, sp: WinchSetpoint) -> io::Result<()> {
        self.ctx
            .write_multiple_registers(0, &encode_setpoint(sp))
            .await
            .map_err(modbus_err)?
            .map_err(modbus_err)
    }
}

impl WinchDriver for ModbusWinch {
    fn read(&mut self) -> BoxFuture<'_, io::Result<WinchReading>> {
        Box::pin(self.do_read())
    }
    fn write(&mut self, sp: WinchSetpoint) -> BoxFuture<'_, io::Result<()>> {
        Box::pin(self.do_write(sp))
    }
}
