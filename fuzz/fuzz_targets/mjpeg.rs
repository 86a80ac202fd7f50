//! MJPEG over HTTP: the multipart/x-mixed-replace parser fed the body in arbitrary chunks,
//! the boundary parameter of the Content-Type header, and the JPEG decoder on every part.
#![no_main]

use endotwin_hal::drivers::mjpeg::{boundary_from_content_type, decode_jpeg, MultipartParser};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    // Input: one Content-Type line, then the body.
    let Some(nl) = data.iter().position(|&b| b == b'\n') else { return };
    let (head, body) = (&data[..nl], &data[nl + 1..]);
    let Some(&chunk) = body.first() else { return };
    let body = &body[1..];
    let ct = String::from_utf8_lossy(head);
    let boundary = boundary_from_content_type(&ct).unwrap_or_else(|| "frame".into());
    let mut p = MultipartParser::new(&boundary);
    let mut parts = 0usize;
    for c in body.chunks(1 + chunk as usize) {
        p.push(c);
        let mut calls = 0usize;
        while let Some(part) = p.next_part() {
            calls += 1;
            assert!(calls <= body.len() + 1, "the parser makes progress");
            if let Ok(jpeg) = part {
                parts += 1;
                if let Ok((w, h, rgb)) = decode_jpeg(&jpeg) {
                    assert_eq!(rgb.len(), 3 * w as usize * h as usize);
                }
            }
        }
        assert!(p.buffered() <= body.len());
    }
    assert!(parts <= body.len() + 1);
});
