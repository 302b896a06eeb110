//! JPEG decoding with libjpeg-turbo, the decoder behind OpenCV's `imread` and Pillow.
//!
//! VPR-Bench's techniques see the pixels libjpeg-turbo decodes (accurate integer IDCT, fancy
//! upsampling: TurboJPEG's defaults, which are also OpenCV's and Pillow's). The `image` crate's
//! pure-Rust decoder differs from it by up to 4 grey levels on about 10 % of pixels, enough to
//! move HOG descriptors by 2.6e-3, so every JPEG the toolkit reads goes through here unless the
//! crate is built without the `libjpeg-turbo` feature (then `pure-rust-jpeg` decodes).
//!
//! Decoding is strict: a JPEG that libjpeg-turbo can only decode with a warning (a truncated
//! file, corrupt entropy-coded data) is an error, since its pixels would be partly invented.

use std::path::Path;

use image::{DynamicImage, GrayImage, RgbImage};

use crate::{DataError, Result};

/// The largest decoded image accepted, in bytes (as the `image` crate's default limit), so that a
/// header claiming 65,535 × 65,535 pixels cannot make the decoder allocate gigabytes.
pub const MAX_DECODED_BYTES: usize = 512 << 20;

/// Whether `bytes` start like a JPEG file (the SOI marker and the first marker's 0xFF).
pub fn is_jpeg(bytes: &[u8]) -> bool {
    bytes.starts_with(&[0xFF, 0xD8, 0xFF])
}

/// Decodes a JPEG file's bytes: a one-component JPEG to 8-bit grey, any other to 8-bit RGB;
/// `path` names the file in errors.
#[cfg(feature = "libjpeg-turbo")]
pub fn decode(path: &Path, bytes: &[u8]) -> Result<DynamicImage> {
    use turbojpeg::{Colorspace, Decompressor, Image, PixelFormat};

    let fail = |reason: String| DataError::Jpeg {
        path: path.to_owned(),
        reason,
    };
    let mut decompressor = Decompressor::new().map_err(|e| fail(e.to_string()))?;
    let header = decompressor
        .read_header(bytes)
        .map_err(|e| fail(e.to_string()))?;
    let (format, channels) = match header.colorspace {
        Colorspace::Gray => (PixelFormat::GRAY, 1),
        Colorspace::CMYK | Colorspace::YCCK => {
            return Err(fail("cmyk jpeg images are not supported".into()));
        }
        _ => (PixelFormat::RGB, 3),
    };
    let (width, height) = (header.width, header.height);
    let size = width
        .checked_mul(height)
        .and_then(|n| n.checked_mul(channels))
        .filter(|&n| n <= MAX_DECODED_BYTES)
        .ok_or_else(|| {
            fail(format!(
                "{width}x{height} pixels exceed the decoding limit of {} MiB",
                MAX_DECODED_BYTES >> 20
            ))
        })?;
    let (w, h) = (
        u32::try_from(width).map_err(|_| fail("width out of range".into()))?,
        u32::try_from(height).map_err(|_| fail("height out of range".into()))?,
    );
    let mut pixels = vec![0u8; size];
    let image = Image {
        pixels: pixels.as_mut_slice(),
        width,
        pitch: width * channels,
        height,
        format,
    };
    // TurboJPEG reports a warning (corrupt or truncated data) as an error too: strict on purpose.
    decompressor
        .decompress(bytes, image)
        .map_err(|e| fail(e.to_string()))?;
    let too_small = || fail("decoded buffer does not fit the header".into());
    Ok(if channels == 1 {
        DynamicImage::ImageLuma8(GrayImage::from_raw(w, h, pixels).ok_or_else(too_small)?)
    } else {
        DynamicImage::ImageRgb8(RgbImage::from_raw(w, h, pixels).ok_or_else(too_small)?)
    })
}

/// Decodes a JPEG file's bytes with the `image` crate (this build has no libjpeg-turbo).
#[cfg(not(feature = "libjpeg-turbo"))]
pub fn decode(path: &Path, bytes: &[u8]) -> Result<DynamicImage> {
    image::load_from_memory_with_format(bytes, image::ImageFormat::Jpeg).map_err(|error| {
        DataError::Image {
            path: path.to_owned(),
            error,
        }
    })
}

#[cfg(all(test, feature = "libjpeg-turbo"))]
mod tests {
    use super::*;

    /// A 2x1 RGB JPEG written by libjpeg (4:4:4, quality 100) for the round trip below.
    fn tiny_jpeg() -> Vec<u8> {
        let image = turbojpeg::Image {
            pixels: &[200u8, 10, 10, 10, 200, 10][..],
            width: 2,
            pitch: 6,
            height: 1,
            format: turbojpeg::PixelFormat::RGB,
        };
        let mut c = turbojpeg::Compressor::new().unwrap();
        c.set_quality(100).unwrap();
        c.set_subsamp(turbojpeg::Subsamp::None).unwrap();
        c.compress_to_vec(image).unwrap()
    }

    #[test]
    fn decodes_rgb_and_refuses_truncation() {
        let bytes = tiny_jpeg();
        assert!(is_jpeg(&bytes));
        let img = decode(Path::new("t.jpg"), &bytes).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (2, 1));
        // Quality 100 without subsampling keeps each channel within a few levels.
        let px = img.get_pixel(0, 0).0;
        assert!(px[0] > 190 && px[1] < 25 && px[2] < 25, "{px:?}");

        let cut = &bytes[..bytes.len() - 10];
        let msg = decode(Path::new("cut.jpg"), cut).unwrap_err().to_string();
        assert!(msg.starts_with("cut.jpg: cannot decode jpeg:"), "{msg}");
        let msg = decode(Path::new("junk.jpg"), b"\xFF\xD8\xFFjunk")
            .unwrap_err()
            .to_string();
        assert!(msg.starts_with("junk.jpg: cannot decode jpeg:"), "{msg}");
    }
}
