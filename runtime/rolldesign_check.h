/*
 * rolldesign_check.h - compile-time check that a generated header fits this runtime, with a
 * readable #error. Include it after the generated header and rolldesign_runtime.h, once per
 * vehicle, with RD_CHECK_PREFIX set to the header's macro prefix:
 *
 *   #include "mmst_table2.h"
 *   #include "rolldesign_runtime.h"
 *   #define RD_CHECK_PREFIX MMST_TABLE2
 *   #include "rolldesign_check.h"
 *
 * (No include guard on purpose: it is included once per vehicle.) An undefined macro reads as 0
 * in #if, so a header that is not a rolldesign header fails the schema check too.
 *
 * cppcheck's MISRA addon (2.10) reports rule 2.5 (unused macro) on the caller's
 * `#define RD_CHECK_PREFIX`, because this file #undefs it after the #if lines that use it: a
 * false positive, suppressed at the caller's #define (docs/misra.md, RD-D5).
 */
#ifndef ROLLDESIGN_RUNTIME_H
#error "rolldesign_check.h: include rolldesign_runtime.h first"
#endif
#ifndef RD_CHECK_PREFIX
#error "rolldesign_check.h: #define RD_CHECK_PREFIX to the header's macro prefix (e.g. MMST_TABLE2)"
#endif

#if RD_CAT(RD_CHECK_PREFIX, _SCHEMA_VERSION) != RD_SCHEMA_VERSION
#error "rolldesign: the generated header's PREFIX_SCHEMA_VERSION differs from this runtime's RD_SCHEMA_VERSION (regenerate the header with a matching rolldesign, or update the runtime)"
#endif

#if RD_CAT(RD_CHECK_PREFIX, _SCALAR_IS_DOUBLE) != RD_REAL_IS_DOUBLE
#error "rolldesign: the generated header's scalar type differs from the runtime's (set output.c_scalar in the spec, or build the runtime with -DRD_REAL_IS_DOUBLE=0/1)"
#endif

#if RD_CAT(RD_CHECK_PREFIX, _N_MODELS) > RD_MAX_MODELS
#error "rolldesign: the generated header's bank has more models than RD_MAX_MODELS (build every unit with -DRD_MAX_MODELS=<n>)"
#endif

/* Undefined again, so that the next vehicle can define it (MISRA C:2012 rule 20.5, advisory:
 * deviation RD-D4 in docs/misra.md). */
/* cppcheck-suppress misra-c2012-20.5 ; deviation RD-D4 (docs/misra.md): one check per vehicle */
#undef RD_CHECK_PREFIX
