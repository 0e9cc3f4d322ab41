//! Cross-slope from the bumper laser heights and the IMU roll.
