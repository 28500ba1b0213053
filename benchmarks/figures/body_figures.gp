set terminal pngcairo size 1000,400 noenhanced
set key outside right
set grid
set output 'benchmarks/figures/body_evolution.png'
set title 'root_height over time (body)'
set xlabel 'frame'
set yrange [-10.1269:155.165]
plot for [i=2:5] 'benchmarks/figures/body_evolution.dat' using 1:i with lines title columnhead(i)
set output 'benchmarks/figures/body_distribution.png'
set autoscale y
set title 'Distribution of root_height (body)'
set xlabel 'root_height'
set ylabel 'share of frames'
plot for [i=2:5] 'benchmarks/figures/body_distribution.dat' using 1:i with linespoints title columnhead(i)
