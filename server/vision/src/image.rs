//! Owned colour and depth images, and borrowed views over camera buffers (RGB8, BGRA8, 16-bit
//! depth) that let the tracker read a frame without copying it. A depth of 0 means "no reading".

use crate::VisionError;

/// Read access to an 8-bit colour buffer of some channel layout, so detection is written once
/// for RGB and BGRA frames and the layout is resolved at compile time.
pub trait PixelSource: Copy {
    /// Bytes per pixel (3 for RGB, 4 for BGRA).
    const BYTES_PER_PIXEL: usize;
    /// Byte offsets of red, green and blue inside one pixel.
    const R: usize;
    const G: usize;
    const B: usize;
    fn width(&self) -> u32;
    fn height(&self) -> u32;
    fn bytes(&self) -> &[u8];

    /// Whether the buffer really holds `width × height` pixels; functions that cannot return an
    /// error check this and treat an inconsistent view as an empty image instead of panicking.
    fn is_consistent(&self) -> bool {
        pixel_count(self.width(), self.height())
            .and_then(|n| n.checked_mul(Self::BYTES_PER_PIXEL))
            .is_some_and(|n| n == self.bytes().len())
    }

    /// The (r, g, b) of pixel (x, y); the caller keeps x, y inside the image.
    #[inline(always)]
    fn rgb(&self, x: u32, y: u32) -> (u8, u8, u8) {
        let i = (y as usize * self.width() as usize + x as usize) * Self::BYTES_PER_PIXEL;
        let px = &self.bytes()[i..i + Self::BYTES_PER_PIXEL];
        (px[Self::R], px[Self::G], px[Self::B])
    }
}

fn pixel_count(width: u32, height: u32) -> Option<usize> {
    (width as usize).checked_mul(height as usize)
}

fn check_len(width: u32, height: u32, per_pixel: usize, actual: usize) -> Result<(), VisionError> {
    let expected = pixel_count(width, height)
        .and_then(|n| n.checked_mul(per_pixel))
        .unwrap_or(usize::MAX);
    if expected == actual {
        Ok(())
    } else {
        Err(VisionError::BufferSize {
            width,
            height,
            expected,
            actual,
        })
    }
}

fn check_scale(metres_per_unit: f32) -> Result<(), VisionError> {
    if metres_per_unit.is_finite() && metres_per_unit > 0.0 {
        Ok(())
    } else {
        Err(VisionError::DepthScale(metres_per_unit))
    }
}

/// An owned RGB8 image, row-major, 3 bytes per pixel.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ColorImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

impl ColorImage {
    /// A black image.
    pub fn new(width: u32, height: u32) -> Self {
        let n = pixel_count(width, height).unwrap_or(0) * 3;
        Self {
            width,
            height,
            data: vec![0; n],
        }
    }

    pub fn view(&self) -> RgbView<'_> {
        RgbView {
            width: self.width,
            height: self.height,
            data: &self.data,
        }
    }

    pub fn from_rgb_image(img: ::image::RgbImage) -> Self {
        let (width, height) = img.dimensions();
        Self {
            width,
            height,
            data: img.into_raw(),
        }
    }

    pub fn to_rgb_image(&self) -> ::image::RgbImage {
        ::image::RgbImage::from_raw(self.width, self.height, self.data.clone())
            // A ColorImage whose public fields were set inconsistently becomes a black image of
            // its stated size rather than a panic.
            .unwrap_or_else(|| ::image::RgbImage::new(self.width, self.height))
    }

    /// Copies any colour view (for example a camera's BGRA buffer) into an RGB image.
    pub fn from_view<P: PixelSource>(view: P) -> Self {
        if !view.is_consistent() {
            return Self::new(0, 0);
        }
        let mut data = Vec::with_capacity(view.bytes().len() / P::BYTES_PER_PIXEL * 3);
        for px in view.bytes().chunks_exact(P::BYTES_PER_PIXEL) {
            data.extend_from_slice(&[px[P::R], px[P::G], px[P::B]]);
        }
        Self {
            width: view.width(),
            height: view.height(),
            data,
        }
    }

    /// Sets pixel (x, y); pixels outside the image are ignored.
    pub fn put(&mut self, x: u32, y: u32, rgb: [u8; 3]) {
        if x < self.width && y < self.height {
            let i = (y as usize * self.width as usize + x as usize) * 3;
            if let Some(px) = self.data.get_mut(i..i + 3) {
                px.copy_from_slice(&rgb);
            }
        }
    }
}

/// An owned 16-bit depth map, row-major; 0 means no reading.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u16>,
    /// Metres per raw unit: 0.001 for millimetres (Kinect, PCL), 0.0002 for TUM's 5000 units/m.
    pub metres_per_unit: f32,
}

impl DepthImage {
    /// A depth map with no readings.
    pub fn new(width: u32, height: u32, metres_per_unit: f32) -> Self {
        let n = pixel_count(width, height).unwrap_or(0);
        Self {
            width,
            height,
            data: vec![0; n],
            metres_per_unit,
        }
    }

    pub fn view(&self) -> DepthView<'_> {
        DepthView {
            width: self.width,
            height: self.height,
            data: &self.data,
            metres_per_unit: self.metres_per_unit,
        }
    }

    /// Takes a 16-bit greyscale image (PNG or TIFF depth) as raw depth units.
    pub fn from_luma16(
        img: ::image::ImageBuffer<::image::Luma<u16>, Vec<u16>>,
        metres_per_unit: f32,
    ) -> Result<Self, VisionError> {
        check_scale(metres_per_unit)?;
        let (width, height) = img.dimensions();
        Ok(Self {
            width,
            height,
            data: img.into_raw(),
            metres_per_unit,
        })
    }

    /// Takes a decoded image file as a depth map; only 16-bit single-channel images qualify,
    /// because converting 8-bit or colour images would silently invent depth values.
    pub fn from_dynamic_image(
        img: ::image::DynamicImage,
        metres_per_unit: f32,
    ) -> Result<Self, VisionError> {
        match img {
            ::image::DynamicImage::ImageLuma16(buf) => Self::from_luma16(buf, metres_per_unit),
            other => Err(VisionError::DepthFormat(format!("{:?}", other.color()))),
        }
    }
}

/// A borrowed RGB8 buffer, row-major, 3 bytes per pixel.
#[derive(Clone, Copy, Debug)]
pub struct RgbView<'a> {
    pub width: u32,
    pub height: u32,
    pub data: &'a [u8],
}

impl<'a> RgbView<'a> {
    /// Checks that `data` holds exactly `width × height × 3` bytes.
    pub fn new(width: u32, height: u32, data: &'a [u8]) -> Result<Self, VisionError> {
        check_len(width, height, 3, data.len())?;
        Ok(Self {
            width,
            height,
            data,
        })
    }

    pub fn from_rgb_image(img: &'a ::image::RgbImage) -> Self {
        Self {
            width: img.width(),
            height: img.height(),
            data: img.as_raw(),
        }
    }
}

impl PixelSource for RgbView<'_> {
    const BYTES_PER_PIXEL: usize = 3;
    const R: usize = 0;
    const G: usize = 1;
    const B: usize = 2;
    fn width(&self) -> u32 {
        self.width
    }
    fn height(&self) -> u32 {
        self.height
    }
    fn bytes(&self) -> &[u8] {
        self.data
    }
}

/// A borrowed BGRA8 buffer (the Kinect v2 SDK's and many capture APIs' layout), 4 bytes per
/// pixel; alpha is ignored.
#[derive(Clone, Copy, Debug)]
pub struct BgraView<'a> {
    pub width: u32,
    pub height: u32,
    pub data: &'a [u8],
}

impl<'a> BgraView<'a> {
    /// Checks that `data` holds exactly `width × height × 4` bytes.
    pub fn new(width: u32, height: u32, data: &'a [u8]) -> Result<Self, VisionError> {
        check_len(width, height, 4, data.len())?;
        Ok(Self {
            width,
            height,
            data,
        })
    }
}

impl PixelSource for BgraView<'_> {
    const BYTES_PER_PIXEL: usize = 4;
    const R: usize = 2;
    const G: usize = 1;
    const B: usize = 0;
    fn width(&self) -> u32 {
        self.width
    }
    fn height(&self) -> u32 {
        self.height
    }
    fn bytes(&self) -> &[u8] {
        self.data
    }
}

/// A borrowed 16-bit depth buffer, row-major; 0 means no reading.
#[derive(Clone, Copy, Debug)]
pub struct DepthView<'a> {
    pub width: u32,
    pub height: u32,
    pub data: &'a [u16],
    pub metres_per_unit: f32,
}

impl<'a> DepthView<'a> {
    /// Checks the buffer length and that the scale is positive and finite.
    pub fn new(
        width: u32,
        height: u32,
        data: &'a [u16],
        metres_per_unit: f32,
    ) -> Result<Self, VisionError> {
        check_len(width, height, 1, data.len())?;
        check_scale(metres_per_unit)?;
        Ok(Self {
            width,
            height,
            data,
            metres_per_unit,
        })
    }

    /// Whether the buffer and scale are usable; see [`PixelSource::is_consistent`].
    pub fn is_consistent(&self) -> bool {
        pixel_count(self.width, self.height).is_some_and(|n| n == self.data.len())
            && self.metres_per_unit.is_finite()
            && self.metres_per_unit > 0.0
    }

    /// Depth in metres at (x, y), `None` without a reading or outside the image.
    pub fn depth_m(&self, x: u32, y: u32) -> Option<f64> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let raw = *self
            .data
            .get(y as usize * self.width as usize + x as usize)?;
        (raw != 0).then(|| f64::from(raw) * f64::from(self.metres_per_unit))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn views_check_their_buffers() {
        assert!(RgbView::new(2, 2, &[0; 12]).is_ok());
        assert!(matches!(
            RgbView::new(2, 2, &[0; 11]),
            Err(VisionError::BufferSize { expected: 12, .. })
        ));
        assert!(BgraView::new(2, 1, &[0; 8]).is_ok());
        assert!(BgraView::new(2, 1, &[0; 6]).is_err());
        assert!(DepthView::new(2, 1, &[0; 2], 0.001).is_ok());
        assert!(DepthView::new(2, 1, &[0; 2], 0.0).is_err());
        assert!(DepthView::new(2, 1, &[0; 3], 0.001).is_err());
    }

    #[test]
    fn bgra_reads_as_rgb() {
        let bgra = [10u8, 20, 30, 255, 1, 2, 3, 255];
        let view = BgraView::new(2, 1, &bgra).expect("valid");
        assert_eq!(view.rgb(0, 0), (30, 20, 10));
        let rgb = ColorImage::from_view(view);
        assert_eq!(rgb.data, vec![30, 20, 10, 3, 2, 1]);
        let round = ColorImage::from_rgb_image(rgb.to_rgb_image());
        assert_eq!(round, rgb);
    }

    #[test]
    fn depth_reads_metres_and_zero_is_invalid() {
        let depth = DepthImage {
            width: 2,
            height: 1,
            data: vec![0, 1500],
            metres_per_unit: 0.001,
        };
        let view = depth.view();
        assert_eq!(view.depth_m(0, 0), None);
        assert!((view.depth_m(1, 0).expect("valid") - 1.5).abs() < 1e-6);
        assert_eq!(view.depth_m(2, 0), None);
    }
}
