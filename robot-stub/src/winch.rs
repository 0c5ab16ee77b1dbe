//! The winch drive's Modbus face: the register map of `WINCH.md`, served over Modbus TCP by
//! tokio-modbus. The plant's winch is simulated in [`crate::plant`]; this module holds the
//! drive's register image, which the simulation loop and the Modbus server share: the loop
//! publishes readings into it every tick and takes the setpoints from it.

use crate::plant::{Plant, WinchMode};
use std::future::Future;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use tokio_modbus::prelude::*;
use tokio_modbus::server::tcp::{Server, accept_tcp_connection};

pub use domain::winch::{MAX_SPEED_SET, MAX_TENSION_SET, WATCHDOG_S, fault, holding, input};

/// The shared register image.
#[derive(Debug, Default, Clone)]
pub struct Image {
    /// Holding registers.
    pub holding: [u16; holding::COUNT as usize],
    /// Input registers.
    pub input: [u16; input::COUNT as usize],
    /// Watchdog written at least once.
    watchdog_armed: bool,
    /// Last watchdog value seen by the simulation, and when it changed (s).
    watchdog_seen: (u16, f64),
    /// Latched watchdog fault.
    watchdog_fault: bool,
    /// A fault reset was requested.
    reset_requested: bool,
}

/// The drive: the register image behind a lock, shared by the Modbus server and the plant loop.
#[derive(Debug, Clone, Default)]
pub struct WinchDrive {
    image: Arc<Mutex<Image>>,
}

impl WinchDrive {
    /// A drive in TENSION mode holding the plant's power-up back-tension (as the plant starts).
    pub fn new() -> WinchDrive {
        let d = WinchDrive::default();
        {
            let mut i = d.image.lock().expect("winch image");
            i.holding[holding::MODE as usize] = 2;
            i.holding[holding::TENSION_SET as usize] = crate::plant::DEFAULT_BACK_TENSION_N as u16;
            i.input[input::MODE as usize] = 2;
        }
        d
    }

    /// A copy of the register image.
    pub fn snapshot(&self) -> Image {
        self.image.lock().expect("winch image").clone()
    }

    /// One simulation tick: apply the setpoints to the plant's winch, run the watchdog, then
    /// publish the readings. `now_s` is simulation time.
    pub fn sync(&self, plant: &mut Plant, now_s: f64) {
        let mut i = self.image.lock().expect("winch image");
        let wd = i.holding[holding::WATCHDOG as usize];
        if wd != i.watchdog_seen.0 {
            i.watchdog_seen = (wd, now_s);
            i.watchdog_armed = true;
        }
        if i.watchdog_armed && now_s - i.watchdog_seen.1 > WATCHDOG_S {
            i.watchdog_fault = true;
        }
        if std::mem::take(&mut i.reset_requested) {
            plant.reset_winch_faults();
            i.watchdog_fault = false;
            i.watchdog_seen.1 = now_s;
        }
        let mode = if i.watchdog_fault {
            WinchMode::Lock
        } else {
            match i.holding[holding::MODE as usize] {
                1 => WinchMode::Speed(f64::from(i.holding[holding::LINE_SPEED_SET as usize] as i16) * 1e-4),
                2 => WinchMode::Tension(f64::from(i.holding[holding::TENSION_SET as usize])),
                _ => WinchMode::Lock,
            }
        };
        plant.set_winch(mode);

        let w = &plant.winch;
        let payout_mm = (w.payout_m * 1e3).round() as i32;
        let mut faults = 0;
        if w.over_tension {
            faults |= fault::OVER_TENSION;
        }
        if w.kinked {
            faults |= fault::SLACK;
        }
        if i.watchdog_fault {
            faults |= fault::WATCHDOG;
        }
        let heartbeat = i.input[input::HEARTBEAT as usize].wrapping_add(1);
        i.input = [
            (payout_mm >> 16) as u16,
            payout_mm as u16,
            ((w.line_speed_m_s * 1e4).round() as i16) as u16,
            w.tension_n.round().clamp(0.0, 65535.0) as u16,
            faults,
            match mode {
                WinchMode::Lock => 0,
                WinchMode::Speed(_) => 1,
                WinchMode::Tension(_) => 2,
            },
            u16::from(w.brake),
            heartbeat,
        ];
    }

    /// Read input registers as Modbus function 04 would.
    pub fn read_input(&self, addr: u16, n: u16) -> Result<Vec<u16>, ExceptionCode> {
        self.read(Table::Input, addr, n)
    }

    fn read(&self, table: Table, addr: u16, n: u16) -> Result<Vec<u16>, ExceptionCode> {
        let i = self.image.lock().expect("winch image");
        let regs: &[u16] = match table {
            Table::Holding => &i.holding,
            Table::Input => &i.input,
        };
        let (a, n) = (usize::from(addr), usize::from(n));
        if n == 0 || a + n > regs.len() {
            return Err(ExceptionCode::IllegalDataAddress);
        }
        Ok(regs[a..a + n].to_vec())
    }

    /// Write holding registers as Modbus function 16 would (validated whole, all or nothing).
    pub fn write(&self, addr: u16, values: &[u16]) -> Result<(), ExceptionCode> {
        let mut i = self.image.lock().expect("winch image");
        let a = usize::from(addr);
        if values.is_empty() || a + values.len() > holding::COUNT as usize {
            return Err(ExceptionCode::IllegalDataAddress);
        }
        // Validate everything before changing anything: a bad write changes nothing.
        for (k, &v) in values.iter().enumerate() {
            let ok = match (a + k) as u16 {
                holding::MODE => v <= 2,
                holding::LINE_SPEED_SET => (v as i16).unsigned_abs() <= MAX_SPEED_SET as u16,
                holding::TENSION_SET => v <= MAX_TENSION_SET,
                holding::COMMAND => v <= 1,
                _ => true,
            };
            if !ok {
                return Err(ExceptionCode::IllegalDataValue);
            }
        }
        for (k, &v) in values.iter().enumerate() {
            if (a + k) as u16 == holding::COMMAND {
                if v == 1 {
                    i.reset_requested = true;
                }
            } else {
                i.holding[a + k] = v;
            }
        }
        Ok(())
    }

    /// Serve Modbus TCP on `listener` until `stop` resolves.
    pub async fn serve(
        self,
        listener: tokio::net::TcpListener,
        stop: impl Future<Output = ()> + Send + Sync + 'static,
    ) {
        let server = Server::new(listener);
        let new_service = move |_addr: SocketAddr| Ok(Some(self.clone()));
        let on_connected = |stream, addr| {
            let new_service = new_service.clone();
            async move { accept_tcp_connection(stream, addr, new_service) }
        };
        let on_error = |e| tracing::warn!("modbus connection error: {e}");
        if let Err(e) = server.serve_until(&on_connected, on_error, stop).await {
            tracing::error!("modbus server stopped: {e}");
        }
    }
}

#[derive(Clone, Copy)]
enum Table {
    Holding,
    Input,
}

impl tokio_modbus::server::Service for WinchDrive {
    type Request = SlaveRequest<'static>;
    type Response = Response;
    type Exception = ExceptionCode;
    type Future = Pin<Box<dyn Future<Output = Result<Response, ExceptionCode>> + Send>>;

    fn call(&self, req: Self::Request) -> Self::Future {
        let r = match req.request {
            Request::ReadHoldingRegisters(a, n) => {
                self.read(Table::Holding, a, n).map(Response::ReadHoldingRegisters)
            }
            Request::ReadInputRegisters(a, n) => {
                self.read(Table::Input, a, n).map(Response::ReadInputRegisters)
            }
            Request::WriteSingleRegister(a, v) => {
                self.write(a, &[v]).map(|()| Response::WriteSingleRegister(a, v))
            }
            Request::WriteMultipleRegisters(a, vs) => {
                let n = vs.len() as u16;
                self.write(a, &vs).map(|()| Response::WriteMultipleRegisters(a, n))
            }
            _ => Err(ExceptionCode::IllegalFunction),
        };
        Box::pin(std::future::ready(r))
    }
}
