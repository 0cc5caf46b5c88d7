//! 3-vector arithmetic for the geometry code: axis directions, slice
//! order, origins moved along axes, the preview's camera.

/// A 3-vector.
pub type Vec3 = [f64; 3];

/// `a · b`.
pub fn dot(a: Vec3, b: Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// `a × b`.
pub fn cross(a: Vec3, b: Vec3) -> Vec3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// `|a|`.
pub fn length(a: Vec3) -> f64 {
    dot(a, a).sqrt()
}

/// `a + b`.
pub fn add(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// `a − b`.
pub fn sub(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// `k a`.
pub fn scale(a: Vec3, k: f64) -> Vec3 {
    [a[0] * k, a[1] * k, a[2] * k]
}

/// `a / |a|`, or `a` itself when it is zero.
pub fn normalized(a: Vec3) -> Vec3 {
    let l = length(a);
    scale(a, if l > 0.0 { 1.0 / l } else { 1.0 })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn products_and_lengths() {
        let (x, y) = ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
        assert_eq!(cross(x, y), [0.0, 0.0, 1.0]);
        assert_eq!(dot(x, y), 0.0);
        assert_eq!(length([3.0, 4.0, 0.0]), 5.0);
        assert_eq!(normalized([0.0, 0.0, 2.0]), [0.0, 0.0, 1.0]);
        assert_eq!(normalized([0.0; 3]), [0.0; 3]);
        assert_eq!(sub(add(x, y), y), x);
        assert_eq!(scale(y, -2.0), [0.0, -2.0, 0.0]);
    }
}
