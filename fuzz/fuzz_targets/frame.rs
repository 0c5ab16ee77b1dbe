//! One frame's bytes (COBS data, no delimiter) through `decode_frame`, both directions: it
//! returns a message or an error, never panics; a message it returns encodes back to a frame
//! that decodes to the same message, byte for byte (nothing is acted on that the wire did not
//! say).
#![no_main]

use libfuzzer_sys::fuzz_target;
use protocol::{Downlink, Envelope, MAX_FRAME_LEN, Uplink, decode_frame, encode_frame};

fn round_trip<M>(data: &[u8])
where
    M: serde::de::DeserializeOwned + serde::Serialize + std::fmt::Debug,
{
    let mut frame = data.to_vec();
    if let Ok(env) = decode_frame::<M>(&mut frame) {
        let mut out = [0u8; MAX_FRAME_LEN];
        // A message decoded from at most a frame's bytes fits a frame again.
        let n = encode_frame(&env, &mut out).expect("a decoded message encodes");
        assert_eq!(out[n - 1], 0, "an encoded frame ends with its delimiter");
        let mut again = out[..n - 1].to_vec();
        let back: Envelope<M> = decode_frame(&mut again).expect("an encoded frame decodes");
        // Compared as encoded bytes: a float field may hold NaN, which is not equal to itself
        // (the robot refuses a non-finite command value; decoding it is not the decoder's fault).
        let mut twice = [0u8; MAX_FRAME_LEN];
        let m = encode_frame(&back, &mut twice).expect("it encodes again");
        assert_eq!(&twice[..m], &out[..n], "{env:?} came back as {back:?}");
    }
}

fuzz_target!(|data: &[u8]| {
    round_trip::<Uplink>(data);
    round_trip::<Downlink>(data);
});
