set terminal pngcairo size 1000,400 noenhanced
set key outside right
set grid
set output 'benchmarks/figures/face_evolution.png'
set title 'JawOpen over time (face)'
set xlabel 'frame'
set yrange [-0.0749115:0.224735]
plot for [i=2:5] 'benchmarks/figures/face_evolution.dat' using 1:i with lines title columnhead(i)
set output 'benchmarks/figures/face_distribution.png'
set autoscale y
set title 'Distribution of JawOpen (face)'
set xlabel 'JawOpen'
set ylabel 'share of frames'
plot for [i=2:5] 'benchmarks/figures/face_distribution.dat' using 1:i with linespoints title columnhead(i)
