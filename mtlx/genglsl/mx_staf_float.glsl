#include "mx_staf_lib.glsl"

void mx_staf_float(float A, float D, float R, float O, float time, sampler2D phi, int phi_samples,
                   float j_min, float j_max, int phi_filtertype, int phi_uaddressmode,
                   out float result)
{
    result = A * mx_staf_curve(phi, R * time - O, j_min, j_max, phi_filtertype).r + D;
}
