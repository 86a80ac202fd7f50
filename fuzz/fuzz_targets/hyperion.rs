//! Hyperion codec: request, response and peak decoders, the peak-to-grating mapping, and the
//! round trip of whatever decodes.
#![no_main]

use endotwin_hal::drivers::hyperion::{decode_peaks, decode_request, decode_response, encode_peaks, encode_request, encode_response, map_peaks, ResponseHeader};
use endotwin_hal::{CoreSpec, FbgCalibration, Stamp};
use libfuzzer_sys::fuzz_target;

fn calibration() -> FbgCalibration {
    let cores: Vec<CoreSpec> = (0..4).map(|c| CoreSpec { radius_m: if c == 0 { 0.0 } else { 35e-6 }, angle_rad: c as f64 * 2.1 }).collect();
    let ng = 8;
    let grating_s_m = (0..ng).map(|j| 0.05 + 0.1 * j as f64).collect();
    let base_wavelength_nm = (0..ng * cores.len()).map(|i| 1520.0 + 4.0 * (i / cores.len()) as f64).collect();
    FbgCalibration {
        cores,
        grating_s_m,
        base_wavelength_nm,
        photoelastic: 0.22,
        thermal_per_k: 6.7e-6,
        spin_rad_per_m: 0.0,
        sensed_length_m: 0.8,
        active_length_m: 0.1,
    }
}

fuzz_target!(|data: &[u8]| {
    let Some((&sel, buf)) = data.split_first() else { return };
    match sel % 4 {
        0 => {
            if let Ok((r, used)) = decode_request(buf) {
                assert!(used <= buf.len());
                if let Ok(bytes) = encode_request(&r.command, &r.argument, r.options) {
                    let (again, n) = decode_request(&bytes).expect("an encoded request decodes");
                    assert_eq!(again, r);
                    assert_eq!(n, bytes.len());
                }
            }
        }
        1 => {
            if let Ok(h) = ResponseHeader::decode(buf) {
                let _ = h.body_len();
            }
            if let Ok((r, used)) = decode_response(buf) {
                assert!(used <= buf.len());
                let bytes = encode_response(r.status, &r.message, &r.content);
                let (again, _) = decode_response(&bytes).expect("an encoded response decodes");
                assert_eq!(again.content, r.content);
            }
        }
        _ => {
            if let Ok(frame) = decode_peaks(buf) {
                let bytes = encode_peaks(&frame).expect("a decoded frame encodes");
                // Bytes 4..8 are the reserved field, which the decoder ignores.
                let mut want = buf.to_vec();
                want[4..8].fill(0);
                assert_eq!(bytes, want, "peak data round trip");
                let s = map_peaks(&frame, &calibration(), Stamp::new(0, 0));
                assert_eq!(s.wavelength_nm.len(), s.valid.len());
                for (w, v) in s.wavelength_nm.iter().zip(&s.valid) {
                    assert!(!v || w.is_finite(), "a valid grating has a finite wavelength");
                }
            }
        }
    }
});
