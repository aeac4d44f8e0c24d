#include "mx_staf_lib.glsl"

void mx_staf_image_float(sampler2D A, sampler2D D, sampler2D R, sampler2D O, float time,
                         sampler2D phi, int phi_samples, float j_min, float j_max,
                         vec2 texcoord, int uaddressmode,
                         int vaddressmode, int filtertype, out float result)
{
    float lod = mx_staf_lod(A, texcoord);  // the four maps share one size
    float a = mx_staf_factor(A, texcoord, lod, uaddressmode, vaddressmode, filtertype).r;
    float d = mx_staf_factor(D, texcoord, lod, uaddressmode, vaddressmode, filtertype).r;
    float r = mx_staf_factor(R, texcoord, lod, uaddressmode, vaddressmode, filtertype).r;
    float o = mx_staf_factor(O, texcoord, lod, uaddressmode, vaddressmode, filtertype).r;
    result = a * mx_staf_curve(phi, r * time - o, j_min, j_max, 1).r + d;
}
