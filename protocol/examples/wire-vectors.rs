//! Prints the test-vector section of WIRE.md (between its `vectors:begin` and `vectors:end`
//! markers): `cargo run -p protocol --example wire-vectors`. The crate's tests check that the
//! page and this output agree.
use protocol::vectors::{Vector, all};
use protocol::{MAX_FRAME_LEN, encode_frame};

fn main() {
    for (name, v) in all() {
        let mut buf = [0u8; MAX_FRAME_LEN];
        let (n, body) = match &v {
            Vector::Down(e) => (encode_frame(e, &mut buf), postcard::to_allocvec(e)),
            Vector::Up(e) => (encode_frame(e, &mut buf), postcard::to_allocvec(e)),
        };
        let (n, body) = (n.expect("vector encodes"), body.expect("vector serialises"));
        println!("#### `{name}`\n\n`{v:?}`\n");
        println!("Envelope, postcard ({} bytes):\n```\n{}\n```", body.len(), hex(&body));
        println!("Frame on the wire ({n} bytes):\n```hex {name}\n{}\n```\n", hex(&buf[..n]));
    }
}

fn hex(b: &[u8]) -> String {
    b.chunks(16)
        .map(|c| c.iter().map(|x| format!("{x:02x}")).collect::<Vec<_>>().join(" "))
        .collect::<Vec<_>>()
        .join("\n")
}
