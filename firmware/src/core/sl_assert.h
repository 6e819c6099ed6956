/* Compile-time assertion usable in C99 (and C++ tests). */
#ifndef SL_ASSERT_H
#define SL_ASSERT_H
#if defined(__cplusplus)
#define SL_STATIC_ASSERT(cond, name) static_assert((cond), #name)
#elif defined(__STDC_VERSION__) && __STDC_VERSION__ >= 201112L
#define SL_STATIC_ASSERT(cond, name) _Static_assert((cond), #name)
#else
#define SL_STATIC_ASSERT(cond, name) typedef char sl_static_assert_##name[(cond) ? 1 : -1]
#endif
#endif
