//! Dynamixel Protocol 2.0: the incremental packet reader fed the input in arbitrary chunks,
//! byte unstuffing, and the encode/decode round trip of every packet it accepts.
#![no_main]

use endotwin_hal::drivers::dynamixel::{decode_packet, stuff, unstuff, PacketReader};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&chunk, bytes)) = data.split_first() else { return };
    let chunk = 1 + chunk as usize;
    let mut r = PacketReader::new();
    let mut packets = 0usize;
    for c in bytes.chunks(chunk) {
        r.push(c);
        // Every call consumes at least a byte or asks for more: bounded by the input length.
        let mut calls = 0usize;
        while let Some(p) = r.next_packet() {
            calls += 1;
            assert!(calls <= bytes.len() + 1, "the reader makes progress");
            if let Ok(p) = p {
                packets += 1;
                let again = decode_packet(&p.encode()).expect("an encoded packet decodes").expect("whole packet");
                assert_eq!(again, p);
            }
        }
        assert!(r.buffered() <= bytes.len());
    }
    assert!(packets <= bytes.len() / 10 + 1);
    let _ = decode_packet(bytes);
    if let Ok(raw) = unstuff(bytes) {
        let _ = stuff(&raw);
    }
});
