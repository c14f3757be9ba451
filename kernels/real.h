/* real / real2: a kernel's working precision, REAL_DOUBLE 1 (double; the includer enables
 * cl_khr_fp64) or 0 (float). For kernels that do not need the vector types of common.h. */
#ifndef CLISAR_REAL_H
#define CLISAR_REAL_H
#ifndef REAL_DOUBLE
#error "REAL_DOUBLE must be defined (0 or 1)"
#endif
#if REAL_DOUBLE
typedef double real;
typedef double2 real2;
#else
typedef float real;
typedef float2 real2;
#endif
#endif
